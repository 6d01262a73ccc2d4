import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

# The longest modules first: `make test` runs the suite on all cores (pytest-xdist, one module
# per worker at a time), and a long module started last would leave the other cores idle.
# `make test` passes --no-loadscope-reorder: pytest-xdist's loadscope otherwise starts the
# modules with the most tests first, which put the one-test ROS reproductions (2-4 minutes
# each) last, on both workers at once.
LONGEST_FIRST = (
    "test_ftcc",  # in-process first, on both workers: they fill numba's on-disk cache, so the
    "test_formation",  # ROS runs' nodes load their kernels (in a fresh clone, 12 + 15 node
    # processes compiling at once were not ready after 126 s)
    "test_ros_fire",  # the two long poles next
    "test_ros_formation",
    "test_ros_realtime",  # holds the machine alone (it waited 100 s behind test_ros_fire)
    "test_distribution",  # network namespaces; two realtime runs that hold the machine alone
    "test_ros_bridge",  # realtime mixed fleets: hold the machine alone
    "test_process_faults",
    "test_fire_mission",
    "test_ros_stack",
    "test_node_boundary",
    "test_figures",
    "test_inspect",
    "test_view",
)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Every test holds the CPU shared (``helpers.cpu_share``) through its set-up, call and
    tear-down (module fixtures included, which run in-process missions too), so that one that
    needs the machine alone can have it."""
    from helpers import cpu_share

    with cpu_share():
        yield


@pytest.fixture
def shared_machine():
    """Holds the machine shared for a test that starts ROS runs itself (``helpers.machine``)."""
    from helpers import machine

    with machine():
        yield


def pytest_collection_modifyitems(config, items):
    def rank(item):
        name = Path(str(item.fspath)).stem
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)
