"""LunarNav synthetic Moon: cratered terrain, Hapke-shaded imagery, rover lidar and stereo."""
