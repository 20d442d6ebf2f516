"""Orchestration layer: study files, the HDF5 stage cache and the job runner.

This package is the only part of cddopt that imports yaml, pydantic, h5py and
joblib; the physics stages stay pure.

- :mod:`cddopt.study.loader` — safe YAML 1.2 loading with line/column of every
  key, pydantic validation errors mapped to ``file:line:col: field: message``.
- :mod:`cddopt.study.cache` — content-addressed HDF5 stage cache, one atomically
  published file per entry, checksummed, with quarantine of corrupt entries; its keys
  are :mod:`cddopt.study.keys`, its payload encoding :mod:`cddopt.study.h5codec`.
- :mod:`cddopt.study.fsio` — the one atomic file writer, temp-file cleaner, folder locks.
- :mod:`cddopt.study.runner` — ordered fan-out of jobs over joblib workers with a
  failure row per job instead of a crashed sweep.
"""

from cddopt.study.errors import CacheError, StudyFileError

__all__ = ["CacheError", "StudyFileError"]
