"""The transport harness that loses and delays messages on purpose (``SWARM_IMPAIR``): its
parser names what is wrong, its drops follow the stated probability, and ``swarm run`` refuses
a bad one before anything starts."""

import json
import math

import pytest

from helpers import swarm
from swarm_interfaces.impairment import ImpairedLink, Impairment, parse_impairment


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{", "SWARM_IMPAIR: not JSON"),
        ("[1]", "expected a JSON object"),
        ('{"uav": "uav0", "drop": 0.1}', "unknown key 'drop'"),
        ('{"loss": 0.1}', "uav: expected a UAV name"),
        ('{"uav": "uav0", "loss": 1.5}', "loss: 1.5 is not a share in [0, 1]"),
        ('{"uav": "uav0", "loss": -0.1}', "loss: -0.1 must be finite and >= 0"),
        ('{"uav": "uav0", "delay_s": "50ms"}', "delay_s: expected a number"),
        ('{"uav": "uav0", "delay_s": true}', "delay_s: expected a number"),
        ('{"uav": "uav0", "start_s": 5, "end_s": 5}', "end_s must be after start_s"),
        ('{"uav": "uav0", "seed": 1.5}', "seed: expected an integer"),
    ],
)
def test_a_bad_impairment_is_refused_with_the_field(text, message):
    with pytest.raises(ValueError, match="^SWARM_IMPAIR: ") as err:
        parse_impairment(text)
    assert message in str(err.value)


def test_drops_follow_the_loss_and_the_window():
    imp = parse_impairment(
        '{"uav": "uav0", "loss": 0.2, "delay_s": 0.05, "start_s": 1, "end_s": 3}'
    )
    assert imp == Impairment("uav0", 0.2, 0.05, 1.0, 3.0, 0)
    link = ImpairedLink(imp, "uav1")
    assert [link.admit(t) for t in (0.0, 0.99, 3.0, 10.0)] == [0.0] * 4  # outside the window
    outcomes = [link.admit(2.0) for _ in range(20_000)]
    dropped = sum(o is None for o in outcomes)
    # Binomial(20000, 0.2): mean 4000, sd 57; 5 sd either way.
    assert abs(dropped - 4000) < 5 * math.sqrt(20_000 * 0.2 * 0.8)
    assert all(o == 0.05 for o in outcomes if o is not None)
    assert (link.dropped, link.delayed) == (dropped, 20_000 - dropped)
    # Seeded per receiver: the same receiver draws the same, another receiver its own.
    again = ImpairedLink(imp, "uav1")
    other = ImpairedLink(imp, "uav2")
    assert [again.admit(2.0) for _ in range(200)] == outcomes[:200]
    assert [other.admit(2.0) for _ in range(200)] != outcomes[:200]
    assert ImpairedLink(Impairment("uav0", loss=1.0), "uav1").admit(0.0) is None


@pytest.mark.parametrize(
    ("value", "args", "message"),
    [
        ('{"uav": "uav0", "loss": 2}', ["--realtime"], "loss: 2.0 is not a share"),
        ('{"uav": "uav7", "loss": 0.1}', ["--realtime"], "uav: unknown UAV 'uav7'"),
        ('{"uav": "uav0", "loss": 0.1}', [], "impairs realtime runs only"),
    ],
)
def test_run_with_a_bad_impairment_exits_2_before_anything_starts(
    tmp_path, monkeypatch, value, args, message
):
    monkeypatch.setenv("SWARM_IMPAIR", value)
    out = tmp_path / "run"
    proc = swarm("run", "hover", *args, "--out", str(out), check=False)
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "SWARM_IMPAIR" in line and message in line
    assert not out.exists()
    json.loads(value)  # the test's own input was JSON
