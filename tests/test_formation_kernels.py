"""The compiled formation layer (numba backend of FormationController) gives the numbers of the
per-follower numpy reference: whole in-process runs, the controller step by step through
blends, l-l followers and a lost UAV, and the safety layer, detours and staggering on random
close encounters."""

import copy

import numpy as np
import pytest
import yaml

from formation_controller import kernels
from formation_controller.formation import FormationController, FormationGains, min_jerk
from formation_controller.graph import FollowerSpec, Formation, formation_from_specs
from quad_dynamics import kernels as dynamics_kernels
from quad_dynamics.model import odometry_from_state
from swarm_bringup.mission import builtin_missions, load_mission, parse_mission
from swarm_bringup.scale import grid_mission
from swarm_bringup.simulator import Simulation
from swarm_interfaces.state import Setpoint

pytestmark = pytest.mark.skipif(not kernels.COMPILED, reason="numba not installed")

TOLERANCE = 1e-12
SETPOINT_FIELDS = (
    "setpoint_position",
    "setpoint_velocity",
    "setpoint_acceleration",
    "setpoint_yaw",
    "setpoint_yaw_rate",
)


def test_the_compiled_backend_is_the_process_default():
    ctrl = FormationController([1], np.zeros((2, 3)))
    assert ctrl.backend == dynamics_kernels.BACKEND == "numba"
    assert FormationController([1], np.zeros((2, 3)), backend="numpy").backend == "numpy"
    with pytest.raises(ValueError, match="backend must be numba or numpy"):
        FormationController([1], np.zeros((2, 3)), backend="fortran")


# -- whole runs -----------------------------------------------------------------------------------
def _triangle_ll_reconfigured():
    """triangle-ll, then uav2 leaves its l-l place for an l-ψ one (20 s) and comes back (35 s):
    blends from and into an l-l target."""
    data = yaml.safe_load(builtin_missions()["triangle-ll"].read_text())
    schedule = data["formation"]["schedule"]
    schedule.append(
        {
            "at_s": 20.0,
            "followers": {
                "uav1": {"parent": "uav0", "distance": 4.0, "angle_deg": 180.0},
                "uav2": {"parent": "uav1", "distance": 4.0, "angle_deg": 90.0},
            },
        }
    )
    schedule.append(dict(schedule[0], at_s=35.0))
    return parse_mission(data, "triangle-ll-reconfigured.yaml")


def _grid_reconfigured(n: int = 30, duration_s: float = 10.0, at_s: float = 3.0):
    """grid_mission(n), and at ``at_s`` every follower takes the slot of its mirror image
    (follower k that of follower n - k): crossing paths, detours and staggered starts."""
    data = yaml.safe_load(grid_mission(n, duration_s=duration_s).to_yaml())
    schedule = data["formation"]["schedule"]
    names = list(schedule[0]["followers"])
    offsets = [schedule[0]["followers"][name]["offset"] for name in names]
    schedule.append(
        {
            "at_s": at_s,
            "followers": {
                name: {"parent": "uav0", "offset": offset}
                for name, offset in zip(names, offsets[::-1], strict=True)
            },
        }
    )
    return parse_mission(data, f"grid-{n}-reconfigured.yaml")


def _run(mission, backend, monkeypatch):
    with monkeypatch.context() as patch:
        patch.setattr(kernels, "BACKEND", backend)
        sim = Simulation(mission)
        assert sim.formation.backend == backend
        return sim, sim.run()


@pytest.mark.parametrize(
    "build",
    [lambda: load_mission("diamond"), _triangle_ll_reconfigured, _grid_reconfigured],
    ids=["diamond", "triangle-ll-reconfigured", "grid30-reconfigured"],
)
def test_whole_runs_give_the_reference_setpoints(build, monkeypatch):
    mission = build()
    _, reference = _run(mission, "numpy", monkeypatch)
    sim, fast = _run(mission, "numba", monkeypatch)
    for field in SETPOINT_FIELDS + ("state",):
        np.testing.assert_allclose(
            getattr(fast, field), getattr(reference, field), rtol=0, atol=TOLERANCE, err_msg=field
        )
    if mission.source.startswith("grid"):
        # The reconfiguration did exercise detours and staggering (blends still in progress).
        blends = list(sim.formation.blends.values())
        assert any(b.climb_m > 0 for b in blends)
        assert len({b.start_s for b in blends}) > 1


# -- the controller, step by step -----------------------------------------------------------------
def _formations(count: int = 7) -> list[Formation]:
    """Three formations of 7 UAVs (uav0 leads) mixing l-ψ and l-l followers; in the third, UAV 1
    has left and the followers that hung on it (3, and 4 through 3) coast into new places."""
    first = formation_from_specs(
        count,
        0,
        {
            1: FollowerSpec((0,), (-3.0, 2.0, 0.0)),
            2: FollowerSpec((0,), (-3.0, -2.0, 0.0)),
            3: FollowerSpec((1, 2), distances=(3.0, 3.0), side=1, offset=(0.0, 0.0, 0.5)),
            4: FollowerSpec((3,), (-2.0, 0.0, 0.0)),
            5: FollowerSpec((1,), (-2.0, 2.0, 0.0)),
            6: FollowerSpec((0, 5), distances=(5.0, 2.5), side=-1),
        },
        version=0,
    )
    second = formation_from_specs(
        count,
        0,
        {
            2: FollowerSpec((0,), (-2.0, -3.0, 0.0)),
            1: FollowerSpec((0, 2), distances=(3.0, 4.0), side=1),
            3: FollowerSpec((1,), (-2.0, 0.0, 0.0)),
            4: FollowerSpec((2, 3), distances=(3.0, 3.0), side=-1),
            5: FollowerSpec((0,), (-7.0, 0.0, 0.0)),
            6: FollowerSpec((5,), (-2.0, 1.0, 0.3)),
        },
        version=1,
    )
    third = formation_from_specs(
        count,
        0,
        {
            1: FollowerSpec((0,), (10.0, 10.0, 0.0)),  # placeholder: UAV 1 is inactive
            2: FollowerSpec((0,), (-2.0, -2.0, 0.0)),
            3: FollowerSpec((0,), (-2.0, 2.0, 0.0)),
            4: FollowerSpec((3,), (-2.0, 0.0, 0.0)),
            5: FollowerSpec((2, 3), distances=(3.0, 3.0), side=1),
            6: FollowerSpec((5,), (-2.0, 0.0, 0.0)),
        },
    )
    graph = third.graph.copy()
    graph[:, 1] = 0
    active = np.ones(count, dtype=bool)
    active[1] = False
    third = Formation(graph, third.slots, version=2, active=active)
    third.validate()
    return [first, second, third]


def _states(rng, count: int, steps: int, dt: float) -> list[np.ndarray]:
    """A random flight: positions near a cluster (close encounters), tilted, turning."""
    state = np.zeros((count, 12))
    state[:, 0:3] = rng.uniform(-3.0, 3.0, (count, 3)) + [0.0, 0.0, 2.0]
    state[:, 3:5] = rng.uniform(-0.2, 0.2, (count, 2))
    state[:, 5] = rng.uniform(-np.pi, np.pi, count)
    out = []
    for _ in range(steps):
        state[:, 6:12] = rng.normal(scale=[0.5, 0.5, 0.2, 0.1, 0.1, 0.4], size=(count, 6))
        state[:, 0:6] += dt * state[:, 6:12]
        out.append(state.copy())
    return out


@pytest.mark.parametrize("followers", [[1, 2, 3, 4, 5, 6], [4]], ids=["all", "one"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_controller_steps_match_the_reference(seed, followers):
    rng = np.random.default_rng(seed)
    dt = 0.01
    states = _states(rng, 7, 90, dt)
    gains = FormationGains(min_transition_s=0.15, max_reconfiguration_speed_m_s=20.0)
    ctrls = {
        backend: FormationController(followers, states[0][:, 0:3], gains, dt, backend=backend)
        for backend in ("numpy", "numba")
    }
    changes = dict(zip((0, 20, 50), _formations(), strict=True))
    kinds = set()
    for k, state in enumerate(states):
        t = k * dt
        odom = odometry_from_state(state, t)
        out = {}
        for backend, ctrl in ctrls.items():
            if k in changes:
                ctrl.set_formation(changes[k], t, odom)
            out[backend] = ctrl.compute(t, odom)
        ref, fast = out["numpy"], out["numba"]
        for field in ("position", "velocity", "acceleration", "yaw", "yaw_rate"):
            np.testing.assert_allclose(
                getattr(fast, field), getattr(ref, field), rtol=0, atol=TOLERANCE, err_msg=field
            )
        np.testing.assert_allclose(
            ctrls["numba"].last_targets, ctrls["numpy"].last_targets, rtol=0, atol=TOLERANCE
        )
        assert ctrls["numba"].blends.keys() == ctrls["numpy"].blends.keys()
        for m, blend in ctrls["numpy"].blends.items():
            other = ctrls["numba"].blends[m]
            assert (other.start_s, other.duration_s, other.climb_m) == (
                blend.start_s,
                blend.duration_s,
                blend.climb_m,
            )
        kinds |= set(ctrls["numba"]._blend_rows.kind.tolist())
    if followers == [1, 2, 3, 4, 5, 6]:
        # Hold (take-off), l-ψ, l-l and coasting old targets were all blended from.
        assert {
            kernels.FROM_HOLD,
            kernels.FROM_LPSI,
            kernels.FROM_GIVEN,
            kernels.FROM_COAST,
        } <= kinds


def test_formation_lookups_match_the_formation():
    ctrl = FormationController([1, 2, 3, 4, 5, 6], np.zeros((7, 3)))
    for formation in _formations():
        table = ctrl._table(formation)
        assert table.roles == formation.roles()
        for m in range(formation.count):
            assert table.parents[m] == formation.parents(m)
            if table.roles[m] == "l-psi":
                np.testing.assert_array_equal(table.edge_offset(m), formation.edge_offset(m))
            if table.roles[m] == "l-l":
                assert table.ll_geometry(m) == formation.ll_geometry(m)
        assert ctrl.flown_by_formation(formation) == [
            m for m in ctrl.followers if formation.roles()[m] in ("l-psi", "l-l")
        ]


# -- safety layer and reconfiguration planning ----------------------------------------------------
def _star(count: int, inactive=()) -> Formation:
    """Every active UAV an l-ψ follower of UAV 0; ``inactive`` UAVs have left."""
    graph = np.zeros((count, count), dtype=int)
    active = np.ones(count, dtype=bool)
    active[list(inactive)] = False
    graph[0, np.flatnonzero(active)[1:]] = 1
    slots = np.column_stack([-np.arange(count, dtype=float), np.zeros(count), np.zeros(count)])
    return Formation(graph, slots, version=0, active=active)


@pytest.mark.parametrize("seed", range(6))
def test_safety_layer_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    count = int(rng.integers(5, 60))
    followers = [int(m) for m in rng.permutation(np.arange(1, count))[: max(1, count // 2)]]
    positions = rng.uniform(-2.0, 2.0, (count, 3))  # crowded: many pairs within 0.8 m
    positions[1] = positions[2]  # two UAVs in one place
    positions = np.round(positions, 1) if seed % 2 else positions  # ties on every axis
    ctrl = FormationController(followers, positions)
    ctrl.formation = _star(count, inactive=[followers[0]] if len(followers) > 1 else [])
    rows = len(followers)
    commanded = positions[followers] + rng.normal(scale=0.3, size=(rows, 3))
    commanded[0] = positions[(followers[0] + 1) % count]  # exactly on another UAV
    if rows > 2:
        commanded[1] = positions[followers[1]]  # its own position
        commanded[2] = positions[(followers[2] + 1) % count] + 1e-12  # closer than 1e-9
    if seed == 5:
        commanded[-1, 1] = np.nan  # a non-finite command: every UAV is visited
    sp = Setpoint(
        0.0,
        commanded,
        rng.normal(size=(rows, 3)),
        rng.normal(size=(rows, 3)),
        rng.uniform(-3, 3, rows),
        np.zeros(rows),
    )
    ref, fast = copy.deepcopy(sp), copy.deepcopy(sp)
    ctrl._separate(ref, positions)
    ctrl._separate_compiled(fast, positions)
    for field in ("position", "velocity", "acceleration"):
        np.testing.assert_allclose(
            getattr(fast, field), getattr(ref, field), rtol=0, atol=TOLERANCE, err_msg=field
        )
    assert not np.array_equal(ref.position, sp.position, equal_nan=True)  # pushes did happen


def _plans(rng, positions, count: int, t: float = 1.0):
    plans = []
    for m in rng.permutation(np.arange(1, positions.shape[0]))[:count]:
        start = positions[m] + rng.normal(scale=0.2, size=3)
        end = rng.uniform(-4.0, 4.0, 3)
        duration = float(rng.uniform(3.0, 9.0))
        plans.append([int(m), start, end, t + float(rng.choice([0.0, 0.5])), duration])
    return plans


@pytest.mark.parametrize("seed", range(6))
def test_detours_match_the_reference(seed):
    rng = np.random.default_rng(seed)
    count = int(rng.integers(4, 40))
    positions = rng.uniform(-4.0, 4.0, (count, 3))
    plans = _plans(rng, positions, int(rng.integers(1, count)))
    ctrl = FormationController(list(range(1, count)), positions)
    ref = ctrl._detours(copy.deepcopy(plans), positions)
    fast = ctrl._detours_compiled(copy.deepcopy(plans), positions)
    assert fast == ref
    if seed == 0:
        assert {0.0, 2.0 * ctrl.gains.command_separation_m} == set(ref.values())


@pytest.mark.parametrize("seed", range(6))
def test_stagger_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    count = int(rng.integers(4, 30))
    positions = rng.uniform(-3.0, 3.0, (count, 3))
    plans = _plans(rng, positions, count - 1)
    ctrl = FormationController(list(range(1, count)), positions)
    ref, fast = copy.deepcopy(plans), copy.deepcopy(plans)
    ctrl._stagger(ref)
    ctrl._stagger_compiled(fast)
    assert [p[3] for p in fast] == [p[3] for p in ref]
    assert [p[3] for p in ref] != [p[3] for p in plans]  # some blends were delayed


# -- scalar images of the numpy primitives --------------------------------------------------------
def test_kernel_primitives_match_numpy_and_python():
    rng = np.random.default_rng(7)
    for u in np.concatenate([rng.uniform(-0.2, 1.2, 2000), [0.0, 1.0, 0.5]]):
        assert kernels._min_jerk(float(u)) == min_jerk(float(u))
        assert kernels._min_jerk_shape(float(u)) == min_jerk(float(u))[0]
        for n in (2, 3, 4, 5):
            assert kernels._pow(float(u), float(n)) == float(u) ** n
    for _ in range(200):
        start, stop = sorted(rng.uniform(-100.0, 100.0, 2))
        want = np.linspace(start, stop, 50)
        assert [kernels._linspace_at(start, stop, 50, k) for k in range(50)] == want.tolist()
    assert kernels._linspace_at(2.5, 2.5, 50, 7) == np.linspace(2.5, 2.5, 50)[7]
