import os
import warnings

os.environ.setdefault("WARP_CACHE_PATH", os.path.join(os.path.dirname(os.path.dirname(__file__)), ".warpcache"))

import pytest  # noqa: E402
import warp as wp  # noqa: E402

wp.config.log_level = wp.LOG_WARNING
warnings.filterwarnings("ignore", message="Joint order is not in depth-first")


@pytest.fixture(scope="session")
def cpu():
    wp.init()
    return "cpu"
