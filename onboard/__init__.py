"""LunarNav onboard library: crater-based absolute localization (numpy, scipy, pyarrow, opencv only)."""
