import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("SITL_RUN_DIR", str(ROOT / ".pytest_cache" / "sitl-run"))


def pytest_sessionstart(session):
    """Compile the numba kernels once, before any test starts a stack: a fresh checkout's first
    autopilot and vehicle would otherwise compile them while their peers and the tests wait
    (about 12 s of CPU on a 2-core machine), and the cache then serves every later process."""
    import subprocess
    warm = ("from autopilot import control; control.load_variants(); "
            "from landing_contract.scenario import defaults; from sitl.plant import VehicleModel; "
            "VehicleModel(defaults()).close()")
    subprocess.run([sys.executable, "-c", warm], cwd=ROOT, capture_output=True, timeout=600)
