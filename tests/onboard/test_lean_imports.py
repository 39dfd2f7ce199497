"""`import onboard` (the flight library) must not pull in the ground-side stack."""
import subprocess
import sys

FORBIDDEN = ("torch", "rasterio", "pycolmap", "pyproj", "pandas", "matplotlib", "sim", "catalog", "pipelines")


def test_import_onboard_is_lean():
    code = ("import sys, onboard, onboard.particle_filter, onboard.parametric, onboard.crb, onboard.global_loc; "
            f"print(','.join(m for m in {FORBIDDEN!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import onboard loaded: {out.stdout.strip()}"
