"""Shots for tools without USD: ``gltf`` writes a shot as glTF 2.0 (``scenic-usd export``),
``viewer`` wraps that GLB in one offline web page (``scenic-usd view``)."""
