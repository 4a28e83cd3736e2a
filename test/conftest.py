import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def params():
    from path_tracking_mpc.config import load_scenario_params

    return load_scenario_params("normal")


@pytest.fixture(scope="session")
def vehicle(params):
    from path_tracking_mpc.config import VehicleParams

    return VehicleParams.from_params(params)
