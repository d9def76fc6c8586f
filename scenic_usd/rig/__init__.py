"""A user's skinned character (a *rig*) driven by generated SMPL22 motion.

* ``joint_map``: which rig joint plays which SMPL22 joint: name tables per skeleton family
  (owned by ``motion.retarget.JOINT_MAPS``, shared with the importers' retargeting onto SMPL),
  a structural fallback and a user JSON map.
* ``rig``: reading the rig (a UsdSkel stage, or a glTF file converted to one).
* ``solve``: SMPL22 motion -> the rig's joint transforms (rotation transfer in a shared rest
  frame, the root scaled by leg length, two-bone foot IK on contacts).
* ``layers``: the per-sample SkelAnimation layers and the shot layer that composes them.

``scenic_usd.retarget`` is the Python API (``scenic-usd retarget`` is its command).
"""
