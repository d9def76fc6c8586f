"""Many conversions or generations from one manifest, on a local process pool or on Ray.

``manifest`` reads and checks the rows, ``tasks`` does one row (idempotent, atomic, never
raising), ``engines`` runs the rows on worker processes that load the model once each, and
``runner`` ties them together with the results file, progress bar and summary. The command
is ``scenic-usd batch convert|generate MANIFEST``.
"""

from scenic_usd.batch.engines import LocalEngine, RayEngine, make_engine
from scenic_usd.batch.manifest import Row, read_manifest
from scenic_usd.batch.runner import Summary, run_batch

__all__ = ["LocalEngine", "RayEngine", "Row", "Summary", "make_engine", "read_manifest", "run_batch"]
