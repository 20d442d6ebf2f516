"""The studies shipped with cddopt, installed as the package data ``cddopt.configs``
(cddopt/study/shipped.py); this folder stays the repository's configs/."""
