"""LunarNav ground side: orbital crater catalogs from NAC-like maps and descent imagery."""
