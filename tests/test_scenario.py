"""Scenario loading and validation (fincoop_net/scenario/, docs/scenarios.md)."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import json
import math
import tempfile
from dataclasses import fields
from pathlib import Path
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest
from helpers import examples
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fincoop_net import scenario as S
from fincoop_net.core import graphs
from fincoop_net.core.params import LawParams
from fincoop_net.core.trajectories import KIND_KEYS, Circle, Lemniscate, Static, sample_path
from fincoop_net.scenario.checks import _close_pairs
from fincoop_net.scenario.io import _parse_text

PAPER_STARTS = ((-0.4, -2.4), (-1.1, -2.4), (-1.1, -2.1), (-0.4, -2.1), (0.3, -2.1))


# --- independent geometry, written here so the tests do not trust the module's own checks ---


def starts_ok(s: S.Scenario) -> list[str]:
    """Every docs/model.md §6 start condition, recomputed from the Scenario's fields."""
    bad = []
    r, lo, hi = s.radius, s.workspace.min, s.workspace.max
    for i, (x, y) in enumerate(s.initial):
        if not (lo[0] + r < x < hi[0] - r and lo[1] + r < y < hi[1] - r):
            bad.append(f"robot {i} outside W-r")
        for k, o in enumerate(s.obstacles):
            if math.dist((x, y), o.center) - o.radius - r <= 0:
                bad.append(f"robot {i} hits obstacle {k}")
        for j in range(i):
            if math.dist((x, y), s.initial[j]) < 2 * r:
                bad.append(f"robots {j},{i} overlap")
    return bad


def path_gap(s: S.Scenario, n: int = 2001) -> float:
    """Smallest distance from any U(t) + d_i to any obstacle surface."""
    pts = sample_path(s.target, s.duration, n)
    return min(
        (
            math.dist((p[0] + d[0], p[1] + d[1]), o.center) - o.radius
            for p in pts
            for d in set(s.formation)
            for o in s.obstacles
        ),
        default=math.inf,
    )


# --- built-ins ---


@pytest.mark.parametrize("name", S.builtin_names())
def test_builtin_loads_valid_and_roomy(name: str) -> None:
    s = S.load(name)
    assert s.name == name and s.source == f"builtin:{name}"
    assert s.description and "\n" not in s.description
    assert starts_ok(s) == []
    assert graphs.is_connected(s.graph) and len(s.graph) == s.n == len(s.formation)
    r, ws = s.radius, s.workspace
    if name.startswith("stress-"):
        return  # deadlock stress layouts are tight on purpose (tests/test_deadlock.py)
    # robots must be able to pass between obstacles and between obstacles and walls
    for k, o in enumerate(s.obstacles):
        assert 0.2 <= o.radius <= 0.35
        walls = (
            o.center[0] - ws.min[0],
            ws.max[0] - o.center[0],
            o.center[1] - ws.min[1],
            ws.max[1] - o.center[1],
        )
        assert min(walls) - o.radius >= 4 * r
        for p in s.obstacles[:k]:
            assert math.dist(o.center, p.center) - o.radius - p.radius >= 4 * r - 1e-12
    if s.formation_auto:
        # The automatic offsets pack the disks around U (docs/model.md §8), not a layout of
        # the built-in: U itself keeps the 2r, and every U + d_i stays reachable (more than r
        # from every obstacle: the loader's warning threshold, test_valid_builtins_have_no_warnings).
        assert path_gap(dataclasses.replace(s, formation=((0.0, 0.0),))) >= 2 * r
        assert path_gap(s) > r
    else:
        assert path_gap(s) >= 2 * r


def test_builtin_list_and_descriptions() -> None:
    names = S.builtin_names()
    assert {"paper-ring5", "lemniscate-ring8", "formation-square4", "static-complete6"} <= set(names)
    desc = dict(S.describe_builtins())
    assert list(desc) == names
    assert all(d and "\n" not in d for d in desc.values())


def test_paper_ring5_is_the_papers_setup() -> None:
    """paper-points5 is the paper's setup (point robots, d_i = 0, no speed limit); the
    default paper-ring5 is the same with disk bodies, a speed limit and automatic offsets."""
    s = S.load(None)
    assert s.name == "paper-ring5"
    assert (s.body, s.kinematics, s.params.max_speed) == ("disk", "single-integrator", 0.5)
    assert s.formation_auto
    assert np.allclose(np.mean(s.formation, axis=0), 0.0, atol=1e-12)
    pts = S.load("paper-points5")
    assert (pts.body, pts.params.max_speed, pts.formation_auto) == ("point", None, False)
    assert pts.formation == ((0.0, 0.0),) * 5
    # the replication keeps eq. (5)'s printed tanh; the product defaults to sign (docs/model.md)
    assert (pts.params.eta, s.params.eta) == ("tanh", "sign")
    assert dataclasses.replace(pts.params, max_speed=0.5, eta="sign") == s.params
    assert (pts.initial, pts.target, pts.obstacles) == (s.initial, s.target, s.obstacles)
    assert pts.workspace == s.workspace
    s = pts
    assert s.initial == PAPER_STARTS
    assert s.radius == 0.1 and s.graph == graphs.ring(5)
    assert (s.params.xi1, s.params.xi2, s.params.kappa) == (2.0, 3.0, 0.8)
    assert (s.duration, s.rate, s.ticks, s.dt) == (40.0, 100.0, 4000, 0.01)
    assert s.workspace == S.Workspace((-3.0, -3.0), (3.0, 3.0))
    assert s.formation == ((0.0, 0.0),) * 5
    assert isinstance(s.target, Circle | Lemniscate) and s.target.omega != 0
    assert len(s.obstacles) >= 3
    lowest = min(p[1] for p in sample_path(s.target, s.duration, 2001))
    for o in s.obstacles:  # in the band between the starts and the target's path
        assert o.center[1] - o.radius > -2.0 and o.center[1] + o.radius < lowest
    assert min(o.center[0] for o in s.obstacles) < -0.4 < max(o.center[0] for o in s.obstacles)


def test_other_builtins_shape() -> None:
    lem = S.load("lemniscate-ring8")
    assert lem.n == 8 and isinstance(lem.target, Lemniscate) and 4 <= len(lem.obstacles) <= 5
    sq = S.load("formation-square4")
    assert sq.n == 4 and sq.raw["target"]["kind"] in ("line", "waypoints") and 2 <= len(sq.obstacles) <= 3
    sides = sorted(math.dist(sq.formation[i], sq.formation[(i + 1) % 4]) for i in range(4))
    assert sides == pytest.approx([0.5] * 4)
    assert sum(d[0] for d in sq.formation) == 0 and sum(d[1] for d in sq.formation) == 0
    st6 = S.load("static-complete6")
    assert st6.n == 6 and st6.graph == graphs.complete(6) and isinstance(st6.target, Static)
    # "behind obstacles": the segment from the swarm's centroid to the target crosses one
    cx = sum(p[0] for p in st6.initial) / 6
    cy = sum(p[1] for p in st6.initial) / 6
    seg = [
        (cx + (st6.target.point[0] - cx) * t / 200, cy + (st6.target.point[1] - cy) * t / 200)
        for t in range(201)
    ]
    assert any(math.dist(p, o.center) < o.radius for p in seg for o in st6.obstacles)


@pytest.mark.parametrize("name", S.builtin_names())
def test_raw_round_trips_through_json_and_msgpack(name: str) -> None:
    s = S.load(name)
    assert S.from_dict(s.raw) == s
    assert S.from_dict(json.loads(json.dumps(s.raw, allow_nan=False))) == s
    assert S.from_dict(msgpack.unpackb(msgpack.packb(s.raw))) == s


def test_load_by_path_and_builtin_prefix(tmp_path: Path) -> None:
    text = (Path(S.__file__).parents[1] / "scenarios" / "paper-ring5.toml").read_text()
    p = tmp_path / "copy.toml"
    p.write_text(text)
    assert S.load(p) == S.load("paper-ring5") == S.load("builtin:paper-ring5") == S.load(str(p))
    assert S.load(p).source == str(p)


def test_name_defaults_to_file_stem(tmp_path: Path) -> None:
    p = tmp_path / "my run.toml"
    p.write_text(toml(top="duration = 10.0\nrate = 50.0\n"))
    s = S.load(p)
    assert s.name == "my-run"
    assert S.from_dict(s.raw).name == "my-run"  # raw carries the defaulted name


def test_missing_file_and_bad_bytes(tmp_path: Path) -> None:
    with pytest.raises(S.ScenarioError, match="no such file.*paper-ring5"):
        S.load(tmp_path / "nope.toml")
    with pytest.raises(S.ScenarioError, match="no such built-in"):
        S.load("builtin:nope")
    bad = tmp_path / "latin.toml"
    bad.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(S.ScenarioError, match=r"^latin\.toml: byte 11: not UTF-8"):
        S.load(bad)
    with pytest.raises(S.ScenarioError, match="cannot read"):
        S.load(tmp_path)


# --- validation: one small TOML file per problem ---

BASE = {
    "top": 'name = "t"\nduration = 10.0\nrate = 50.0\n',
    "robots": '[robots]\nradius = 0.1\ninitial = [[0.0, -2.0], [0.5, -2.0], [1.0, -2.0]]\ngraph = "ring"\n',
    "algorithm": "[algorithm]\nxi1 = 2.0\n",
    "target": '[target]\nkind = "circle"\ncenter = [0.0, 0.0]\nradius = 1.0\nomega = 0.3\n',
    "workspace": "[workspace]\nmin = [-3.0, -3.0]\nmax = [3.0, 3.0]\n",
    "obstacles": "[[obstacles]]\ncenter = [2.0, -2.0]\nradius = 0.2\n",
}
ROB = "[robots]\nradius = 0.1\ninitial = [[0.0, -2.0], [0.5, -2.0], [1.0, -2.0]]\n"
OBS2 = BASE["obstacles"] + "[[obstacles]]\ncenter = [{}, {}]\nradius = {}\n"


def toml(**sections: str | None) -> str:
    parts = {**BASE, **sections}
    return "\n".join(v for v in parts.values() if v is not None)


def target(kind: str, **kw: str) -> str:
    return f'[target]\nkind = "{kind}"\n' + "".join(f"{k} = {v}\n" for k, v in kw.items())


VALID_TARGETS = {
    "static": {"point": "[0.0, 0.0]"},
    "line": {"start": "[0.0, 0.0]", "velocity": "[0.01, 0.0]"},
    "circle": {"center": "[0.0, 0.0]", "radius": "1.0", "omega": "0.3"},
    "lemniscate": {"center": "[0.0, 0.0]", "radius": "1.0", "omega": "0.3"},
    "waypoints": {"points": "[[0.0, 0.0], [1.0, 0.0]]", "times": "[0.0, 5.0]"},
}

CASES = [
    # (id, sections, key the message must name, word it must contain)
    ("syntax", {"top": 'name = "t"\nduration = = 3\n'}, "line 2", "invalid TOML"),
    ("unknown-top", {"top": BASE["top"] + "colour = 1\n"}, "colour", "unknown key"),
    ("unknown-alg", {"algorithm": "[algorithm]\nxi3 = 1.0\n"}, "algorithm.xi3", "unknown key algorithm.xi3"),
    ("unknown-rob", {"robots": ROB + "size = 2\n"}, "robots.size", "unknown key"),
    ("unknown-tgt", {"target": BASE["target"] + "speed = 2\n"}, "target.speed", "unknown key"),
    ("unknown-ws", {"workspace": BASE["workspace"] + "z = 1\n"}, "workspace.z", "unknown key"),
    (
        "unknown-obs",
        {"obstacles": BASE["obstacles"] + 'colour = "red"\n'},
        "obstacles[0].colour",
        "unknown key",
    ),
    ("duration-type", {"top": 'duration = "long"\n'}, "duration", "expected a number"),
    ("duration-nan", {"top": "duration = nan\n"}, "duration", "finite"),
    ("duration-zero", {"top": "duration = 0.0\n"}, "duration", "> 0"),
    ("no-ticks", {"top": "duration = 0.001\nrate = 100.0\n"}, "duration", "no clock tick"),
    ("rate-neg", {"top": "rate = -1\n"}, "rate", "> 0"),
    ("name-bad", {"top": 'name = "a/b"\n'}, "name", "Zenoh"),
    ("desc-type", {"top": "description = 3\n"}, "description", "string"),
    ("robots-not-table", {"top": "robots = 3\n", "robots": None}, "robots", "table"),
    ("obstacles-not-array", {"top": "obstacles = 3\n", "obstacles": None}, "obstacles", "array"),
    ("radius-zero", {"robots": ROB.replace("0.1", "0.0")}, "robots.radius", "> 0"),
    ("radius-bool", {"robots": ROB.replace("0.1", "true")}, "robots.radius", "expected a number"),
    ("radius-missing", {"robots": "[robots]\ninitial = [[0.0, -2.0]]\n"}, "robots.radius", "missing"),
    ("initial-missing", {"robots": "[robots]\nradius = 0.1\n"}, "robots.initial", "missing"),
    ("initial-empty", {"robots": "[robots]\nradius = 0.1\ninitial = []\n"}, "robots.initial", "empty"),
    (
        "initial-triple",
        {"robots": "[robots]\nradius = 0.1\ninitial = [[0.0, -2.0, 1.0]]\n"},
        "robots.initial[0]",
        "pair",
    ),
    (
        "initial-inf",
        {"robots": "[robots]\nradius = 0.1\ninitial = [[0.0, -2.0], [inf, 0.0]]\n"},
        "robots.initial[1]",
        "finite",
    ),
    ("initial-str", {"robots": '[robots]\nradius = 0.1\ninitial = "here"\n'}, "robots.initial", "array"),
    (
        "outside-ws",
        {"robots": "[robots]\nradius = 0.1\ninitial = [[0.0, -2.0], [2.95, 0.0]]\n"},
        "robots.initial[1]",
        "outside the workspace",
    ),
    (
        "in-obstacle",
        {"robots": "[robots]\nradius = 0.1\ninitial = [[0.0, -2.0], [1.95, -2.0]]\n"},
        "robots.initial[1]",
        "starts inside obstacle 0 (clearance -0.25)",
    ),
    # binary-exact numbers: clearance 0.375 - 0.25 - 0.125 is exactly 0
    (
        "touch-obstacle",
        {
            "robots": "[robots]\nradius = 0.125\ninitial = [[0.0, -2.0], [1.0, -2.0]]\n",
            "obstacles": "[[obstacles]]\ncenter = [1.375, -2.0]\nradius = 0.25\n",
        },
        "robots.initial[1]",
        "touches obstacle 0",
    ),
    (
        "robots-overlap",
        {"robots": "[robots]\nradius = 0.1\ninitial = [[0.0, -2.0], [0.15, -2.0]]\n"},
        "robots.initial[1]",
        "overlaps robot 0",
    ),
    ("obstacles-overlap", {"obstacles": OBS2.format(2.1, -1.8, 0.2)}, "obstacles[1]", "overlaps obstacle 0"),
    (
        "obstacle-outside",
        {"obstacles": OBS2.format(2.9, 2.0, 0.2)},
        "obstacles[1]",
        "not inside the workspace",
    ),
    (
        "obstacle-radius",
        {"obstacles": "[[obstacles]]\ncenter = [2.0, -2.0]\nradius = 0.0\n"},
        "obstacles[0].radius",
        "> 0",
    ),
    (
        "obstacle-no-radius",
        {"obstacles": "[[obstacles]]\ncenter = [2.0, -2.0]\n"},
        "obstacles[0].radius",
        "missing",
    ),
    (
        "obstacle-center",
        {"obstacles": "[[obstacles]]\ncenter = 2.0\nradius = 0.2\n"},
        "obstacles[0].center",
        "pair",
    ),
    ("graph-unknown", {"robots": ROB + 'graph = "star"\n'}, "robots.graph", "'star'"),
    (
        "graph-and-edges",
        {"robots": ROB + 'graph = "ring"\nedges = [[0, 1], [1, 2]]\n'},
        "robots.graph",
        "not both",
    ),
    ("edges-range", {"robots": ROB + "edges = [[0, 1], [1, 3]]\n"}, "robots.edges", "outside 0..2"),
    ("edges-float", {"robots": ROB + "edges = [[0, 1.0], [1, 2]]\n"}, "robots.edges[0]", "integers"),
    ("edges-self", {"robots": ROB + "edges = [[0, 1], [1, 1], [1, 2]]\n"}, "robots.edges", "self-loop"),
    ("disconnected", {"robots": ROB + "edges = [[0, 1]]\n"}, "robots.edges", "not connected"),
    (
        "formation-len",
        {"robots": ROB + "formation = [[0.0, 0.3], [0.3, 0.0]]\n"},
        "robots.formation",
        "2 offsets for 3 robots",
    ),
    ("kind-unknown", {"target": target("spiral")}, "target.kind", "'spiral'"),
    ("kind-missing", {"target": "[target]\npoint = [0.0, 0.0]\n"}, "target.kind", "missing"),
    ("target-missing", {"target": None}, "target", "missing table"),
    (
        "times-order",
        {"target": target("waypoints", points="[[0.0, 0.0], [1.0, 0.0]]", times="[1.0, 1.0]")},
        "target.times[1]",
        "increase",
    ),
    (
        "times-len",
        {"target": target("waypoints", points="[[0.0, 0.0], [1.0, 0.0]]", times="[1.0]")},
        "target.times",
        "1 entries for 2 points",
    ),
    ("points-empty", {"target": target("waypoints", points="[]", times="[]")}, "target.points", "empty"),
    (
        "circle-radius",
        {"target": target("circle", center="[0.0, 0.0]", radius="0.0", omega="1.0")},
        "target.radius",
        "> 0",
    ),
    (
        "lemni-radius",
        {"target": target("lemniscate", center="[0.0, 0.0]", radius="-1.0", omega="1.0")},
        "target.radius",
        "> 0",
    ),
    (
        "omega-type",
        {"target": target("circle", center="[0.0, 0.0]", radius="1.0", omega='"fast"')},
        "target.omega",
        "number",
    ),
    (
        "ws-order",
        {"workspace": "[workspace]\nmin = [3.0, -3.0]\nmax = [-3.0, 3.0]\n"},
        "workspace",
        "min must be < max",
    ),
    ("ws-missing", {"workspace": None}, "workspace", "missing table"),
    ("ws-no-max", {"workspace": "[workspace]\nmin = [-3.0, -3.0]\n"}, "workspace.max", "missing"),
    ("kappa", {"algorithm": "[algorithm]\nkappa = 1.5\n"}, "algorithm.kappa", "(0, 1)"),
    ("consensus", {"algorithm": '[algorithm]\nconsensus = "foo"\n'}, "algorithm.consensus", "'foo'"),
    ("xi1-type", {"algorithm": '[algorithm]\nxi1 = "big"\n'}, "algorithm.xi1", "expected a number"),
    ("c0-above-cmax", {"algorithm": "[algorithm]\nc0 = 10.0\nc_max = 5.0\n"}, "algorithm.c0", "c_max"),
    ("law-type", {"algorithm": "[algorithm]\nlaw = 3\n"}, "algorithm.law", "string"),
    ("max-speed-in-alg", {"algorithm": "[algorithm]\nmax_speed = 1.0\n"}, "algorithm.max_speed", "[robots]"),
    ("max-speed-neg", {"robots": ROB + "max_speed = -1.0\n"}, "robots.max_speed", "> 0"),
]


# Scenarios that run safely but cannot be followed exactly: loaded, with a warning that names
# the file, the key and what is wrong (scenario._check_target_path, _check_formation).
WARNING_CASES = [
    ("narrow-gap", {"obstacles": OBS2.format(2.0, -1.45, 0.2)}, "obstacles[1]", "cannot pass between"),
    (
        "formation-close",
        {"robots": ROB + "formation = [[0.0, 0.3], [0.1, 0.3], [0.3, 0.0]]\n"},
        "robots.formation[1]",
        "overlap",
    ),
    (
        "formation-path",
        {
            "robots": ROB + "formation = [[0.0, 0.75], [0.6, 0.0], [-0.6, 0.0]]\n",
            "target": target("static", point="[0.0, 0.0]"),
            "obstacles": "[[obstacles]]\ncenter = [0.0, 1.0]\nradius = 0.2\n",
        },
        "target",
        "path + formation[0] comes within 0.05 m of obstacle 0",
    ),
    # The two "path" cases give d_i = 0 (point bodies): a disk swarm gets offsets, and its
    # warnings name "path + formation[i]" (the formation-path case above).
    (
        "path-obstacle",
        {
            "robots": ROB + 'body = "point"\n',
            "obstacles": "[[obstacles]]\ncenter = [0.0, 1.25]\nradius = 0.2\n",
        },
        "target",
        "path comes within 0.05 m of obstacle 0",
    ),
    (
        "path-outside",
        {
            "robots": ROB + 'body = "point"\n',
            "target": target("line", start="[0.0, 0.0]", velocity="[1.0, 0.0]"),
        },
        "target",
        "path leaves the workspace",
    ),
    (
        "path-outside-circle",
        {"target": target("circle", center="[0.0, 0.0]", radius="2.95", omega="1.0"), "obstacles": None},
        "target",
        "leaves the workspace",
    ),
]


def without(kind: str, key: str) -> str:
    return target(kind, **{k: v for k, v in VALID_TARGETS[kind].items() if k != key})


CASES += [
    (f"{kind}-needs-{key}", {"target": without(kind, key)}, f"target.{key}", "missing")
    for kind, (required, _) in KIND_KEYS.items()
    for key in required
]


def test_base_snippet_and_every_target_kind_are_valid(tmp_path: Path) -> None:
    """The cases below must fail for the reason they name, not because the base is broken."""
    for kind in KIND_KEYS:
        p = tmp_path / f"{kind}.toml"
        p.write_text(toml(target=target(kind, **VALID_TARGETS[kind])))
        assert S.load(p).raw["target"]["kind"] == kind
    assert set(VALID_TARGETS) == set(KIND_KEYS)


@pytest.mark.parametrize(("sections", "key", "word"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_validation_error_names_file_key_and_problem(
    tmp_path: Path, sections: dict, key: str, word: str
) -> None:
    p = tmp_path / "case.toml"
    p.write_text(toml(**sections))
    with pytest.raises(S.ScenarioError) as ei:
        S.load(p)
    lines = str(ei.value).splitlines()
    assert lines == ei.value.errors
    assert all(line.startswith("case.toml: ") for line in lines)
    hits = [line for line in lines if line.startswith(f"case.toml: {key}: ")]
    assert hits, lines
    assert any(word in line for line in hits), lines


def test_all_errors_reported_at_once(tmp_path: Path) -> None:
    p = tmp_path / "many.toml"
    p.write_text(toml(top="duration = -1.0\nrate = 0.0\n", algorithm="[algorithm]\nxi3 = 1\nkappa = 2.0\n"))
    msg = str(pytest.raises(S.ScenarioError, S.load, p).value)
    for key in ("duration", "rate", "algorithm.xi3", "algorithm.kappa"):
        assert f"many.toml: {key}: " in msg
    assert "did you mean xi2" in msg


def test_from_dict_errors_name_the_source() -> None:
    with pytest.raises(S.ScenarioError, match=r"^<dict>: robots: missing table"):
        S.from_dict({"target": {}, "workspace": {}})
    with pytest.raises(S.ScenarioError, match=r"^x\.toml: \(top level\)"):
        S.from_dict([1, 2], source="/a/x.toml")  # type: ignore[arg-type]


def test_from_dict_does_not_alias_input() -> None:
    d = S.load("paper-ring5").raw
    s = S.from_dict(d)
    d["robots"]["initial"][0][0] = 99.0
    assert s.raw["robots"]["initial"][0][0] == -0.4


def test_workspace_halfplanes() -> None:
    ws = S.Workspace((-1.0, -2.0), (3.0, 4.0))
    hp = ws.halfplanes()
    assert len(hp) == 4 and all(math.hypot(*n) == 1.0 for n, _ in hp)
    inside = lambda x, y: all(n[0] * x + n[1] * y <= h for n, h in hp)  # noqa: E731
    assert inside(-1.0, -2.0) and inside(3.0, 4.0) and inside(0.0, 0.0)
    assert (
        not inside(-1.01, 0.0) and not inside(0.0, 4.01) and not inside(3.01, 0.0) and not inside(0.0, -2.01)
    )


def test_params_defaults_and_max_speed() -> None:
    d = S.load("paper-ring5").raw
    d["robots"]["max_speed"] = 1.5
    d["algorithm"] = {"consensus": "sat", "phi": 0.1}
    s = S.from_dict(d)
    assert s.params == LawParams(consensus="sat", phi=0.1, max_speed=1.5)


# --- overrides ---


def test_fewer_robots_takes_the_first() -> None:
    s = S.with_overrides(S.load("paper-ring5"), robots=3)
    assert s.initial == PAPER_STARTS[:3] and s.graph == graphs.ring(3)
    assert s.raw["robots"]["initial"] == [list(p) for p in PAPER_STARTS[:3]]
    assert S.from_dict(s.raw) == s


# Growing by 30 re-runs the automatic formation's search three times (build, again, round
# trip) at seconds each; paper-ring5 keeps that case for the automatic formations, whose
# resize code is the same, and these three are grown by 1 and 7 only.
_GROWN_SLOWLY = {"unicycle-ring5", "lemniscate-ring8", "waypoints-path5"}


@pytest.mark.parametrize(
    ("extra", "name"),
    [(e, n) for e in (1, 7, 30) for n in S.builtin_names() if e < 30 or n not in _GROWN_SLOWLY],
)
def test_more_robots_are_valid_and_deterministic(name: str, extra: int) -> None:
    base = S.load(name)
    n = base.n + extra
    s = S.with_overrides(base, robots=n)
    assert s.n == n and s.initial[: base.n] == base.initial
    assert starts_ok(s) == []
    assert graphs.is_connected(s.graph) and len(s.formation) == n
    again = S.with_overrides(S.load(name), robots=n)
    assert again == s and again.raw == s.raw
    assert len(s.raw["robots"]["initial"]) == n
    assert S.from_dict(s.raw, source=s.source) == s
    # new robots start near the swarm: within a few grid steps of the old starts
    cx = sum(p[0] for p in base.initial) / base.n
    cy = sum(p[1] for p in base.initial) / base.n
    far = max(math.dist((cx, cy), p) for p in s.initial[base.n :])
    assert far <= math.dist((cx, cy), base.workspace.min) + math.dist(base.workspace.min, base.workspace.max)


def test_more_robots_extend_formation() -> None:
    base = S.load("formation-square4")
    s = S.with_overrides(base, robots=9)
    assert s.formation[:4] == base.formation and len(s.raw["robots"]["formation"]) == 9
    for i in range(9):
        for j in range(i):
            assert math.dist(s.formation[i], s.formation[j]) >= 2 * s.radius
    assert path_gap(s) > s.radius
    assert S.with_overrides(s, robots=2).formation == base.formation[:2]


def test_edges_follow_robot_overrides() -> None:
    d = S.load("paper-ring5").raw
    del d["robots"]["graph"]
    d["robots"]["edges"] = [[0, 1], [1, 2], [2, 3], [3, 4], [0, 2]]
    s = S.from_dict(d)
    fewer = S.with_overrides(s, robots=3)
    assert fewer.raw["robots"]["edges"] == [[0, 1], [1, 2], [0, 2]] and fewer.graph == graphs.complete(3)
    more = S.with_overrides(s, robots=7)
    assert graphs.is_connected(more.graph) and more.graph[6] == (5,)
    d["robots"]["edges"] = [[0, 2], [1, 2], [2, 3], [3, 4]]
    with pytest.raises(
        S.ScenarioError, match=r"(?s)robots\.edges: the graph is not connected.*after --robots 2"
    ):
        S.with_overrides(S.from_dict(d), robots=2)


def test_duration_override() -> None:
    s = S.with_overrides(S.load("paper-ring5"), duration=5)
    assert s.duration == 5.0 and s.ticks == 500 and s.raw["duration"] == 5.0
    with pytest.raises(S.ScenarioError, match=r"duration: must be > 0.*\n.*--duration -1"):
        S.with_overrides(S.load("paper-ring5"), duration=-1)
    with pytest.raises(S.ScenarioError, match="--duration: expected a number"):
        S.with_overrides(S.load("paper-ring5"), duration="5")  # type: ignore[arg-type]


def test_bad_robot_counts() -> None:
    s = S.load("paper-ring5")
    for bad in (0, -3, True, 2.5):
        with pytest.raises(S.ScenarioError, match=r"^builtin:paper-ring5: --robots: expected an integer"):
            S.with_overrides(s, robots=bad)  # type: ignore[arg-type]
    with pytest.raises(S.ScenarioError, match="no collision-free room for 9995 more"):
        S.with_overrides(s, robots=10000)
    assert S.with_overrides(s) is s and S.with_overrides(s, robots=5) == s


# --- properties: nothing but ScenarioError escapes ---

coord = st.floats(-5, 5, allow_nan=False)


@st.composite
def scenario_dicts(draw: st.DrawFn) -> dict:
    """Random scenarios. Half are 'tidy' (small robots and obstacles, points well inside the
    box) so that a good share loads and the invariants of a loaded scenario get exercised;
    the rest roam freely, beyond the walls included, to hit every rejection."""
    tidy = draw(st.booleans())
    lo = (draw(st.floats(-6, 0)), draw(st.floats(-6, 0)))
    size = st.floats(3, 10) if tidy else st.floats(0.5, 10)
    hi = (lo[0] + draw(size), lo[1] + draw(size))
    m = 0.8 if tidy else -1.0  # margin of drawn points from the walls
    pt = st.tuples(st.floats(lo[0] + m, hi[0] - m), st.floats(lo[1] + m, hi[1] - m)).map(list)
    n = draw(st.integers(1, 4 if tidy else 6))
    robots: dict = {
        "radius": draw(st.floats(0.01, 0.05 if tidy else 0.6)),
        "initial": draw(st.lists(pt, min_size=n, max_size=n)),
    }
    g = draw(st.sampled_from(["ring", "path", "complete", "edges"]))
    if g == "edges":
        robots["edges"] = draw(st.lists(st.lists(st.integers(0, n), min_size=2, max_size=2), max_size=8))
    else:
        robots["graph"] = g
    if draw(st.booleans()):
        off = st.floats(-0.3, 0.3) if tidy else coord
        robots["formation"] = draw(st.lists(st.tuples(off, off).map(list), min_size=n, max_size=n))
    kind = draw(st.sampled_from(sorted(KIND_KEYS)))
    tgt: dict = {"kind": kind}
    if kind == "static":
        tgt["point"] = draw(pt)
    elif kind == "line":
        v = st.floats(-0.02, 0.02) if tidy else st.floats(-1, 1)
        tgt |= {"start": draw(pt), "velocity": [draw(v), draw(v)]}
    elif kind == "waypoints":
        k = draw(st.integers(1, 4))
        tgt |= {"points": draw(st.lists(pt, min_size=k, max_size=k))}
        tgt["times"] = sorted(draw(st.lists(st.floats(0, 20), min_size=k, max_size=k, unique=True)))
    else:
        rad = st.floats(0.01, 0.4) if tidy else st.floats(0.01, 4)
        tgt |= {"center": draw(pt), "radius": draw(rad), "omega": draw(st.floats(-2, 2))}
    orad = st.floats(0.01, 0.2 if tidy else 1.5)
    obstacles = [
        {"center": draw(pt), "radius": draw(orad)} for _ in range(draw(st.integers(0, 2 if tidy else 5)))
    ]
    return {
        "duration": draw(st.floats(0.1, 20)),
        "rate": draw(st.floats(1, 100)),
        "robots": robots,
        "target": tgt,
        "workspace": {"min": list(lo), "max": list(hi)},
        "obstacles": obstacles,
    }


@functools.cache
def builtin(name: str) -> S.Scenario:
    """A built-in, loaded once per process: the property tests below start from one on
    every example (a Scenario is frozen; copy its ``raw`` before changing it)."""
    return S.load(name)


def check_loaded(s: S.Scenario) -> None:
    assert starts_ok(s) == []
    assert graphs.is_connected(s.graph)
    for k, o in enumerate(s.obstacles):
        for p in s.obstacles[:k]:
            assert math.dist(o.center, p.center) > o.radius + p.radius
    assert S.from_dict(json.loads(json.dumps(s.raw, allow_nan=False))) == s


@settings(max_examples=examples(150), deadline=None)
@given(scenario_dicts())
def test_random_scenarios_load_or_raise_scenario_error(d: dict) -> None:
    try:
        s = S.from_dict(d)
    except S.ScenarioError as e:
        assert all(line.startswith("<dict>: ") for line in e.errors)
        return
    check_loaded(s)
    # a path through an obstacle loads, but never silently
    warned = any("comes within" in w or "goes through" in w for w in s.warnings)
    assert spot_gap(s) > s.radius - 1e-9 or not s.obstacles or warned


def spot_gap(s: S.Scenario) -> float:
    """Smallest distance from a spot a robot is sent to -- U(t_k) + d_i, or U(t_k + tau_i) for a
    trail formation -- to any obstacle surface, at the instants the loader samples (every tick,
    up to MAX_PATH_SAMPLES): between ticks the law is never given a spot."""
    n = max(2, min(s.ticks + 1, S.MAX_PATH_SAMPLES))
    ts = np.linspace(0.0, s.duration, n)
    u = np.asarray(sample_path(s.target, s.duration, n), dtype=float)
    gaps = [math.inf]
    for i, d in enumerate(s.formation or ((0.0, 0.0),)):
        if s.formation_lanes:  # a trail in lanes: beside the path
            from fincoop_net.core.lanes import lane_offset

            lag, w, sh = s.formation_lags[i], s.formation_lanes[i], s.formation_shift
            q = u + np.array([lane_offset(s.target.at, lag, w, float(t), sh) for t in ts], dtype=float)
        elif s.formation_lags:
            q = np.array([s.target.at(float(t) + s.formation_lags[i])[0] for t in ts], dtype=float)
        else:
            q = u + np.asarray(d)
        gaps += [float((np.hypot(*(q - o.center).T) - o.radius).min()) for o in s.obstacles]
    return min(gaps)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)
PATHS = [
    ("name",), ("duration",), ("rate",), ("robots",), ("robots", "radius"), ("robots", "initial"),
    ("robots", "graph"), ("robots", "edges"), ("robots", "formation"), ("robots", "max_speed"),
    ("algorithm",), ("algorithm", "kappa"), ("algorithm", "law"), ("target",), ("target", "kind"),
    ("target", "center"), ("target", "radius"), ("target", "points"), ("workspace",), ("workspace", "min"),
    ("obstacles",), ("description",), ("robots", "body"), ("robots", "kinematics"),
    ("robots", "max_turn_rate"), ("robots", "control_offset"), ("robots", "headings"),
    ("robots", "sensing_range"), ("world",), ("world", "engine"), ("world", "sensing_delay_ticks"),
    ("world", "max_command_age_ticks"), ("world", "command_lead_ticks"),
]  # fmt: skip


@settings(max_examples=examples(100), deadline=None)
@given(st.sampled_from(S.builtin_names()), st.sampled_from(PATHS), json_values)
def test_garbage_values_raise_scenario_error_only(name: str, path: tuple, value: object) -> None:
    d = copy.deepcopy(builtin(name).raw)
    node = d
    for k in path[:-1]:
        node = node.setdefault(k, {})
    node[path[-1]] = value
    with contextlib.suppress(S.ScenarioError):
        check_loaded(S.from_dict(d))


@settings(max_examples=examples(100), deadline=None)
@given(st.binary(max_size=200))
def test_garbage_files_raise_scenario_error_only(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "g.toml"
        p.write_bytes(data)
        with pytest.raises(S.ScenarioError, match=r"^g\.toml: "):
            S.load(p)


def _names_and_counts() -> st.SearchStrategy[tuple[str, int]]:
    """A built-in and a robot count: up to 60, or up to 12 where the built-in packs an automatic
    formation (its cost grows steeply with n: seconds per load at 60 robots, and check_loaded loads
    it twice); test_more_robots_are_valid_and_deterministic covers n + 30 of every built-in."""
    return st.sampled_from(S.builtin_names()).flatmap(
        lambda name: st.tuples(st.just(name), st.integers(1, 12 if builtin(name).formation_auto else 60))
    )


@settings(max_examples=examples(20), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_names_and_counts())
def test_random_robot_counts(name_and_n: tuple[str, int]) -> None:
    name, n = name_and_n
    try:
        s = S.with_overrides(builtin(name), robots=n)
    except S.ScenarioError as e:
        assert "--robots" in str(e)
        return
    assert s.n == n
    check_loaded(s)


@pytest.mark.parametrize(
    ("sections", "key", "word"), [c[1:] for c in WARNING_CASES], ids=[c[0] for c in WARNING_CASES]
)
def test_unreachable_target_loads_with_a_warning_naming_file_key_and_problem(
    tmp_path: Path, sections: dict, key: str, word: str
) -> None:
    p = tmp_path / "case.toml"
    p.write_text(toml(**sections))
    s = S.load(p)
    assert all(w.startswith("case.toml: ") for w in s.warnings), s.warnings
    hits = [w for w in s.warnings if w.startswith(f"case.toml: {key}: ")]
    assert any(word in w for w in hits), s.warnings


def test_valid_builtins_have_no_warnings() -> None:
    for name in S.builtin_names():
        assert S.load(name).warnings == (), name


def test_target_through_an_obstacle_runs_without_collision_and_is_said(tmp_path: Path) -> None:
    """The circle passes through obstacle 0 and so do the given formation's slots (a warning,
    not an error): robots stay clear, lag while their slots are out of reach, and the warning
    reaches summary.json. (An automatic formation steers its slots around it:
    tests/test_formation.py.)"""
    from fincoop_net.rundir import simulate_to_dir

    p = tmp_path / "through.toml"
    p.write_text(
        toml(
            top='name = "through"\nduration = 14.0\nrate = 50.0\n',
            robots=BASE["robots"] + "formation = [[0.0, 0.35], [0.3, -0.17], [-0.3, -0.17]]\n",
            target=target("circle", center="[0.0, 0.0]", radius="1.5", omega="0.5"),
            obstacles="[[obstacles]]\ncenter = [0.0, 1.5]\nradius = 0.3\n",
        )
    )
    s = S.load(p)
    assert any("goes through obstacle 0" in w for w in s.warnings), s.warnings
    summary = simulate_to_dir(s, tmp_path / "run")
    assert summary["collisions"] == 0 and summary["min_clearance"] > 0
    assert summary["warnings"] == list(s.warnings)
    assert summary["tracking_error"]["final"] < 0.05  # caught up again past the obstacle


# --- bodies, kinematics, sensing and the [world] table -------------------------------------------


def test_new_keys_default_so_old_files_load() -> None:
    s = S.load("paper-ring5")
    assert (s.body, s.kinematics, s.max_turn_rate) == ("disk", "single-integrator", None)
    assert (s.control_offset, s.sensing_range) == (0.05, 1.0)
    assert (s.world_engine, s.sensing_delay_ticks, s.max_command_age_ticks) == ("builtin", 0, 0)
    assert s.formation_auto is True  # a disk swarm with no formation in the file
    u, _ = s.target.at(0.0)
    assert s.headings == tuple(math.atan2(u[1] - y, u[0] - x) for x, y in s.initial)
    assert S.load("formation-square4").formation_auto is False


def test_new_keys_good_values(tmp_path: Path) -> None:
    p = tmp_path / "k.toml"
    p.write_text(
        toml(
            robots=ROB + 'body = "point"\nkinematics = "unicycle"\nmax_turn_rate = 2.0\n'
            "control_offset = 0.1\nheadings = [0.0, 1.5, -3]\nsensing_range = 2\n",
            world='[world]\nengine = "irsim"\nsensing_delay_ticks = 2\nmax_command_age_ticks = 1\n',
        )
    )
    s = S.load(p)
    assert (s.body, s.kinematics, s.max_turn_rate, s.control_offset) == ("point", "unicycle", 2.0, 0.1)
    assert s.headings == (0.0, 1.5, -3.0) and all(isinstance(h, float) for h in s.headings)
    assert s.sensing_range == 2.0 and isinstance(s.sensing_range, float)
    assert (s.world_engine, s.sensing_delay_ticks, s.max_command_age_ticks) == ("irsim", 2, 1)
    assert s.formation_auto is False  # a point body is never packed


def test_heading_of_a_robot_on_the_target_is_zero() -> None:
    d = S.load("paper-ring5").raw
    d["target"] = {"kind": "static", "point": [-0.4, -2.4]}  # robot 0 stands on it
    s = S.from_dict(d)
    assert s.headings[0] == 0.0
    assert s.headings[1] == 0.0  # robot 1 is straight to its left: faces +x
    assert s.headings[4] == math.atan2(-2.4 - -2.1, -0.4 - 0.3)  # (0.3, -2.1) looks back down-left


NEW_KEY_ERRORS = [
    ('body = "box"', "robots.body: must be one of disk, point, got 'box'"),
    ("body = 1", "robots.body: expected a string, got an integer 1"),
    ('kinematics = "car"', "robots.kinematics: must be one of single-integrator, unicycle, got 'car'"),
    ("max_turn_rate = 0.0", "robots.max_turn_rate: must be > 0, got 0"),
    ('max_turn_rate = "fast"', "robots.max_turn_rate: expected a number, got a string 'fast'"),
    ("control_offset = -0.1", "robots.control_offset: must be > 0, got -0.1"),
    ("sensing_range = 0", "robots.sensing_range: must be > 0, got 0"),
    ("sensing_range = inf", "robots.sensing_range: must be a finite number, got inf"),
    ("headings = [0.0, 1.0]", "robots.headings: has 2 headings for 3 robots (need one per robot)"),
    ('headings = [0.0, "n", 1.0]', "robots.headings[1]: expected a number, got a string 'n'"),
    ("headings = 0.5", "robots.headings: expected an array of numbers, got a float 0.5"),
]
WORLD_ERRORS = [
    ('engine = "gazebo"', "world.engine: must be one of builtin, irsim, got 'gazebo'"),
    ("sensing_delay_ticks = -1", "world.sensing_delay_ticks: must be >= 0, got -1"),
    ("sensing_delay_ticks = 1.5", "world.sensing_delay_ticks: expected an integer, got a float 1.5"),
    ("max_command_age_ticks = true", "world.max_command_age_ticks: expected an integer, got a boolean True"),
    ("max_command_age_ticks = -2", "world.max_command_age_ticks: must be >= 0, got -2"),
    ("command_lead_ticks = -1", "world.command_lead_ticks: must be >= 0, got -1"),
    ("engin = 1", "world.engin: unknown key world.engin (expected one of: engine, sensing_delay_ticks, "
     "max_command_age_ticks, command_lead_ticks, pose_noise; did you mean engine?)"),
]  # fmt: skip


@pytest.mark.parametrize(("line", "message"), NEW_KEY_ERRORS + [(f"[world] {a}", b) for a, b in WORLD_ERRORS])
def test_new_keys_bad_values_exact_message(tmp_path: Path, line: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    if line.startswith("[world] "):
        p.write_text(toml(world="[world]\n" + line.removeprefix("[world] ") + "\n"))
    else:
        p.write_text(toml(robots=ROB + line + "\n"))
    with pytest.raises(S.ScenarioError) as ei:
        S.load(p)
    assert ei.value.errors == [f"bad.toml: {message}"]


def test_world_must_be_a_table(tmp_path: Path) -> None:
    p = tmp_path / "w.toml"
    p.write_text(toml(top='world = "irsim"\n'))
    with pytest.raises(S.ScenarioError) as ei:
        S.load(p)
    assert ei.value.errors == ["w.toml: world: expected a table [world], got a string 'irsim'"]


def test_new_keys_by_set() -> None:
    s = S.with_settings(
        S.load("paper-ring5"),
        [
            "robots.kinematics=unicycle",
            "robots.body=point",
            "robots.max_turn_rate=3",
            "robots.headings=[0, 0, 0, 0, 1]",
            "world.engine=irsim",
            "world.sensing_delay_ticks=2",
        ],
    )
    assert (s.kinematics, s.body, s.max_turn_rate, s.world_engine, s.sensing_delay_ticks) == (
        "unicycle", "point", 3.0, "irsim", 2,
    )  # fmt: skip
    assert s.headings == (0.0, 0.0, 0.0, 0.0, 1.0)
    assert s.raw["world"] == {"engine": "irsim", "sensing_delay_ticks": 2}
    with pytest.raises(S.ScenarioError, match=r"world\.engine: must be one of builtin, irsim, got 'x'"):
        S.with_settings(S.load("paper-ring5"), ["world.engine=x"])


def test_headings_follow_robot_overrides() -> None:
    base = S.with_settings(S.load("paper-ring5"), ["robots.headings=[0.1, 0.2, 0.3, 0.4, 0.5]"])
    assert S.with_overrides(base, robots=3).headings == (0.1, 0.2, 0.3)
    more = S.with_overrides(base, robots=7)
    assert more.headings[:5] == (0.1, 0.2, 0.3, 0.4, 0.5)
    u, _ = more.target.at(0.0)
    assert more.headings[5:] == tuple(math.atan2(u[1] - y, u[0] - x) for x, y in more.initial[5:])
    plain = S.with_overrides(S.load("paper-ring5"), robots=7)  # default headings: all face U(0)
    assert plain.headings == tuple(math.atan2(u[1] - y, u[0] - x) for x, y in plain.initial)


def test_every_complete_example_in_docs_scenarios_loads_clean() -> None:
    """docs/scenarios.md's examples (```toml blocks that start with ``name =``) are real
    scenarios: each loads without error or warning, and every target kind has one."""
    import re

    text = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```toml\n(.*?)```", text, re.S) if b.startswith("name =")]
    kinds = set()
    for b in blocks:
        s = _parse_text(b, "docs/scenarios.md")
        assert s.warnings == (), s.warnings
        kinds.add(type(s.target).__name__.lower())
    assert kinds == set(KIND_KEYS)


# --- one description of the format: the JSON Schema and `fincoop validate` -----------------------

jsonschema = pytest.importorskip("jsonschema")


def _validator():
    sch = S.schema()
    jsonschema.Draft202012Validator.check_schema(sch)
    return jsonschema.Draft202012Validator(sch)


@pytest.mark.parametrize("name", S.builtin_names())
def test_every_builtin_validates_against_the_schema(name: str) -> None:
    assert [e.message for e in _validator().iter_errors(S.load(name).raw)] == []


def test_every_spec_key_is_read_by_the_loader_and_in_the_schema() -> None:
    sch = S.schema()
    for k in S.SPEC:
        if k.table:
            table = sch["properties"][k.table]
            props = (table["items"] if table["type"] == "array" else table)["properties"]
        else:
            props = sch["properties"]
        assert k.name in props, k.path
    # the target kinds' keys are exactly KIND_KEYS' (plus kind)
    target_keys = {k.name for k in S.SPEC if k.table == "target"}
    assert target_keys == {"kind"} | {q for req, opt in KIND_KEYS.values() for q in (*req, *opt)}


def test_algorithm_bounds_agree_with_validate_params() -> None:
    """SPEC's bounds for [algorithm] and core/params.validate_params must not drift apart."""
    from fincoop_net.core.params import validate_params

    for k in (k for k in S.SPEC if k.table == "algorithm" and k.type == "number"):
        edges = [b for b in (k.gt, k.ge, k.lt) if b is not None]
        for b in edges:
            for x in (b - 1e-9, b, b + 1e-9):
                spec_ok = (
                    (k.gt is None or x > k.gt) and (k.ge is None or x >= k.ge) and (k.lt is None or x < k.lt)
                )
                kw = {k.name: x} | ({"c_max": 1e9} if k.name == "c0" else {})
                trial = SimpleNamespace(**{f.name: f.default for f in fields(LawParams)} | kw)
                params_ok = not [p for p in validate_params(trial) if p.startswith(f"{k.name}:")]
                assert spec_ok == params_ok, (k.name, x)


MALFORMED = [
    (("robots", "radius"), -1.0, "robots.radius: must be > 0, got -1"),
    (("robots", "body"), "box", "robots.body: must be one of disk, point, got 'box'"),
    (("world", "sensing_delay_ticks"), -1, "world.sensing_delay_ticks: must be >= 0, got -1"),
    (("robots", "colour"), "red", "robots.colour: unknown key robots.colour"),
    (("target", "velocity"), [1.0, 0.0], "target.velocity: unknown key target.velocity"),
    (("algorithm", "kappa"), 1.5, "algorithm.kappa: must be in (0, 1), got 1.5"),
    (("name",), "a/b", "name: must be 1-64 letters"),
]


@pytest.mark.parametrize(("path", "value", "message"), MALFORMED, ids=[m[2].split(":")[0] for m in MALFORMED])
def test_malformed_is_rejected_by_schema_and_loader(path: tuple, value: object, message: str) -> None:
    d = S.load("paper-ring5").raw
    node = d
    for k in path[:-1]:
        node = node.setdefault(k, {})
    node[path[-1]] = value
    assert list(_validator().iter_errors(d)), "the schema accepted it"
    with pytest.raises(S.ScenarioError) as ei:
        S.from_dict(d, "m.toml")
    assert any(e.startswith(f"m.toml: {message}") for e in ei.value.errors), ei.value.errors


def test_fincoop_validate(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fincoop_net.cli import app

    good = tmp_path / "good.toml"
    good.write_text(toml())
    bad = tmp_path / "bad.toml"
    bad.write_text(toml(robots=ROB + 'body = "box"\n'))
    r = CliRunner().invoke(app, ["validate", str(good), "paper-ring5"])
    lines = r.stdout.splitlines()
    assert r.exit_code == 0 and lines[::2] == [f"{good}: ok", "paper-ring5: ok"], r.output
    # each followed by its formation: kind, mean offset, least clearance of the slot paths
    assert lines[3].startswith("  formation: automatic, rigid, mean offset (0.000, 0.000) m"), lines
    assert "least slot clearance over the run 0.072 m (obstacle 1" in lines[3], lines
    r = CliRunner().invoke(app, ["validate", str(good), str(bad)])
    assert r.exit_code == 2
    assert r.stdout.splitlines()[:1] == [f"{good}: ok"] and len(r.stdout.splitlines()) == 2
    assert r.stderr.splitlines() == [
        "fincoop: error: bad.toml: robots.body: must be one of disk, point, got 'box'"
    ]
    sim = CliRunner().invoke(app, ["simulate", str(bad), "--no-plot", "-o", str(tmp_path / "run")])
    assert sim.exit_code == 2 and sim.stderr.splitlines() == r.stderr.splitlines()
    r = CliRunner().invoke(app, ["validate", "--schema"])
    assert r.exit_code == 0 and json.loads(r.stdout) == S.schema()


def test_docs_scenarios_lists_every_key_of_the_spec_with_its_default() -> None:
    """docs/scenarios.md is hand-written prose around the loader's one definition (S.SPEC):
    every key has a row in its table's section, and a key with a default shows that value."""
    import re
    import tomllib

    text = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text(encoding="utf-8")
    sections: dict[str, str] = {}
    for part in re.split(r"^## ", text, flags=re.M)[1:]:
        head, _, body = part.partition("\n")
        m = re.match(r"`\[\[?(\w+)\]\]?`", head)
        sections["" if head.startswith("Top level") else (m.group(1) if m else head)] = body
    for k in S.SPEC:
        body = sections.get(k.table)
        assert body is not None, f"docs/scenarios.md has no section for [{k.table}]"
        if k.table == "target":  # documented per kind, in one table
            assert f"`{k.name}`" in body, k.path
            continue
        row = next((line for line in body.splitlines() if line.startswith(f"| `{k.name}` |")), None)
        assert row is not None, f"docs/scenarios.md: no row for {k.path}"
        default = row.split("|")[3]
        if k.required:
            assert "required" in default, k.path
        elif k.default is not None:
            shown = re.findall(r"`([^`]+)`", default)
            assert shown and tomllib.loads(f"v = {shown[0]}")["v"] == k.default, (k.path, default)


def test_run_and_simulate_print_the_same_error_line(tmp_path: Path) -> None:
    """A bad scenario is one line, the same in every command (run resolves it before any process)."""
    from typer.testing import CliRunner

    from fincoop_net.cli import app

    bad = tmp_path / "bad.toml"
    bad.write_text(toml(robots=ROB + "max_turn_rate = 0\n", world="[world]\nengine = 1\n"))
    lines = []
    for cmd in ("simulate", "run", "validate"):
        extra = [] if cmd == "validate" else ["--no-plot", "-o", str(tmp_path / cmd)]
        r = CliRunner().invoke(app, [cmd, str(bad), *extra])
        assert r.exit_code == 2, r.output
        lines.append(r.stderr.splitlines())
    assert lines[0] == lines[1] == lines[2]
    assert len(lines[0]) == 2  # every problem, one line each
    assert lines[0][0].startswith("fincoop: error: bad.toml: robots.max_turn_rate: ")
    assert lines[0][1].startswith("fincoop: error: bad.toml: world.engine: ")
    assert not (tmp_path / "run").exists()  # nothing was started or written


def test_a_sensing_range_shorter_than_two_buffers_and_a_ticks_closing_warns():
    from fincoop_net.scenario import load, with_settings

    """docs/model.md §8: a robot must be sensed before it can be inside another's buffer."""
    short = with_settings(load("paper-ring5"), ["robots.sensing_range=0.2"])
    assert any("robots.sensing_range" in w and "0.22 m" in w for w in short.warnings), short.warnings
    assert not any("sensing_range" in w for w in load("paper-ring5").warnings)
    # point robots have no buffers, and without a speed limit there is no closing bound
    assert not with_settings(load("paper-ring5"), ["robots.sensing_range=0.2", "robots.body=point"]).warnings


def test_a_target_as_fast_as_the_speed_limit_warns():
    """Every robot tracks U(t) + d_i: a target that reaches robots.max_speed cannot be kept up
    with there (paper-ring5: a circle of radius 1.5 m, max_speed 0.5 m/s)."""
    from fincoop_net.scenario import load, with_settings

    assert not any("max_speed" in w for w in load("paper-ring5").warnings)  # 0.3 m/s
    assert not with_settings(load("paper-ring5"), ["target.omega=0.33"]).warnings  # 0.495 m/s
    fast = with_settings(load("paper-ring5"), ["target.omega=-0.4"])  # 0.6 m/s, either way round
    hits = [w for w in fast.warnings if w.startswith("builtin:paper-ring5: robots.max_speed: ")]
    assert len(hits) == 1 and "0.5 m/s" in hits[0] and "up to 0.6 m/s" in hits[0], fast.warnings
    # no limit: nothing to fall behind
    raw = {**fast.raw, "robots": {k: v for k, v in fast.raw["robots"].items() if k != "max_speed"}}
    assert not any("max_speed" in w for w in S.from_dict(raw, "free.toml").warnings)


def _pairs_by_matrix(pts, limit):
    """The N x N reference: every pair i < j closer than ``limit``, as numpy computes it."""
    p = np.asarray(pts, dtype=float).reshape(-1, 2)
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
        hits = np.nonzero(np.triu(d < limit, k=1))
    return [(int(i), int(j), float(d[i, j])) for i, j in zip(*hits, strict=True)]


coord = st.one_of(
    st.floats(-3.0, 3.0, allow_nan=False),
    st.sampled_from([0.0, 0.2, -0.2, 0.19999999999999998, 0.4, 1e300, -1e300, 2.6e-245, math.inf, math.nan]),
)


@settings(max_examples=examples(150), deadline=None)
@given(st.lists(st.tuples(coord, coord), max_size=40), st.sampled_from([0.2, 0.1, 1e-3, 1e-140, 1e-310, 5.0]))
@example([(0.0, 0.0), (0.0, 2.646742974873951e-245)], 1e-310)  # far apart in cells, 0.0 as computed
def test_close_pairs_are_the_distance_matrix_pairs(pts, limit):
    """The grid search finds exactly the pairs (and distances) of the full matrix, in order:
    points on cell edges, a pair a rounding under the limit, huge and non-finite values, limits
    so small that a distance's square underflows."""
    assert _close_pairs(tuple(pts), limit) == _pairs_by_matrix(pts, limit)


def test_thousands_of_robots_resolve_without_a_square_matrix(tmp_path):
    """--robots 3000: the extra starts keep 3r apart, and the overlap check finds the one
    pair planted closer than 2r (a grid search, not an N x N matrix of 9 million)."""
    (tmp_path / "wide.toml").write_text(
        'name = "wide"\nduration = 10.0\nrate = 20.0\n'
        '[robots]\nradius = 0.05\ninitial = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]\ngraph = "ring"\n'
        'body = "point"\n[target]\nkind = "circle"\ncenter = [0.0, 0.0]\nradius = 5.0\nomega = 0.1\n'
        "[workspace]\nmin = [-100.0, -100.0]\nmax = [100.0, 100.0]\n"
    )
    s = S.with_overrides(S.load(tmp_path / "wide.toml"), robots=3000)
    xs = s.initial
    assert len(xs) == 3000 and len(set(xs)) == 3000
    assert _close_pairs(xs, 2.999 * s.radius) == []
    planted = (*xs[:-1], (xs[0][0] + 1.5 * s.radius, xs[0][1]))
    assert [(i, j) for i, j, _ in _close_pairs(planted, 2 * s.radius)] == [(0, 2999)]


def _cli(*args: str):
    from typer.testing import CliRunner

    from fincoop_net.cli import app

    return CliRunner().invoke(app, list(args))


def test_validate_lists_every_problem_of_three_one_per_line(tmp_path: Path) -> None:
    """Three mistakes (an unknown key, a bad value, a start inside an obstacle): validate,
    simulate and run name all three at once, one line each, and exit 2."""
    bad = tmp_path / "three.toml"
    bad.write_text(
        toml(
            robots=ROB + "radus = 3\nmax_speed = -1.0\n",
            obstacles="[[obstacles]]\ncenter = [0.5, -2.0]\nradius = 0.2\n",
        )
    )
    want = [
        "fincoop: error: three.toml: robots.radus: unknown key",
        "fincoop: error: three.toml: robots.max_speed: must be > 0, got -1",
        "fincoop: error: three.toml: robots.initial[1]: starts inside obstacle 0",
    ]
    for cmd in (
        ["validate"],
        ["simulate", "--no-plot", "-o", str(tmp_path / "s")],
        ["run", "-o", str(tmp_path / "r")],
    ):
        r = _cli(cmd[0], str(bad), *cmd[1:])
        lines = r.stderr.splitlines()
        assert r.exit_code == 2 and len(lines) == 3, r.output
        assert all(line.startswith(w) for line, w in zip(lines, want, strict=True)), lines
    assert not (tmp_path / "s").exists() and not (tmp_path / "r").exists()


def test_a_malformed_obstacle_does_not_hide_a_start_inside_another():
    """Obstacle 0 has no radius; robot 1 starts inside obstacle 1: both are reported at once,
    the start's line naming obstacle 1 by its own index."""
    obstacles = "[[obstacles]]\ncenter = [2.0, 2.0]\n[[obstacles]]\ncenter = [0.5, -2.0]\nradius = 0.2\n"
    with pytest.raises(S.ScenarioError) as e:
        _parse_text(toml(obstacles=obstacles), "two.toml")
    assert e.value.errors == [
        "two.toml: obstacles[0].radius: missing (an obstacle needs center = [x, y] and radius)",
        "two.toml: robots.initial[1]: starts inside obstacle 1 (clearance -0.3)",
    ]


@pytest.mark.parametrize(
    "text",
    [
        "x = " + "[" * 100_000 + "]" * 100_000,  # deeper than tomllib can recurse
        "[" + ".".join(["a"] * 3000) + "]\n",  # a dotted header tomllib reads without recursing
    ],
    ids=["arrays", "dotted-table"],
)
def test_nesting_deeper_than_any_key_is_one_line_exit_2(tmp_path: Path, text: str) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text(text)
    for cmd in ("validate", "run"):
        r = _cli(cmd, str(deep))
        assert r.exit_code == 2, r.output
        assert len(r.stderr.splitlines()) == 1, r.stderr[:500]
        assert r.stderr.startswith("fincoop: error: deep.toml: (top level): ") and "nest" in r.stderr
    r = _cli("simulate", "--set", "x=" + "[" * 5000 + "]" * 5000, "--no-plot", "-o", str(tmp_path / "s"))
    assert r.exit_code == 2 and len(r.stderr.splitlines()) == 1 and "--set x" in r.stderr, r.stderr[:500]


def test_a_command_lead_beyond_the_run_is_refused(tmp_path: Path) -> None:
    """A lead of at least the run's ticks would apply no command: one line, exit 2, from
    validate and run (the run starts nothing)."""
    f = tmp_path / "lead.toml"
    f.write_text(toml(robots=ROB + "max_speed = 0.5\n", world="[world]\ncommand_lead_ticks = 1000000\n"))
    for cmd in ("validate", "run"):
        r = _cli(cmd, str(f), *(["-o", str(tmp_path / "r")] if cmd == "run" else []))
        assert r.exit_code == 2 and r.stderr.splitlines() == [
            "fincoop: error: lead.toml: world.command_lead_ticks: 1000000 ticks is not shorter than the run "
            "(500 ticks): no command would ever be applied"
        ], r.stderr
    assert not (tmp_path / "r").exists()
    ok = S.with_lead(S.load("paper-ring5"), 3999)  # one tick short of the run: allowed
    assert ok.command_lead_ticks == 3999
    with pytest.raises(S.ScenarioError, match="not shorter than the run"):
        S.with_lead(S.load("paper-ring5"), 4000)


def test_a_path_through_an_obstacle_says_so_and_validate_prints_every_warning(tmp_path: Path) -> None:
    """A path inside an obstacle is 'goes through', with how deep, never a negative
    'comes within'; validate prints every warning and points at no summary.json."""
    f = tmp_path / "through.toml"
    f.write_text(
        toml(
            robots=ROB + 'body = "point"\n',
            target=target("line", start="[-1.8, 0.0]", velocity="[0.25, 0.0]"),
            obstacles="".join(
                f"[[obstacles]]\ncenter = [{x}, 0.0]\nradius = 0.1\n" for x in (-1.5, -1.0, -0.5, 0.0, 0.5)
            ),
        )
    )
    s = S.load(f)
    through = [w for w in s.warnings if "goes through obstacle" in w]
    assert len(through) == 5 and len(s.warnings) > 3, s.warnings
    assert not any("within -" in w for w in s.warnings)
    assert "(at t = " in through[0] and "m inside it" in through[0]
    r = _cli("validate", str(f))
    assert r.exit_code == 0, r.output
    assert r.stderr.splitlines() == [f"fincoop: warning: {w}" for w in s.warnings]
    assert "summary.json" not in r.stderr


def test_a_run_directory_copy_names_the_users_file(tmp_path: Path) -> None:
    """The launcher's scenario.toml carries the user's file name, so its warnings (in every
    process and in summary.json) name my8.toml, not scenario.toml; it loads the same scenario."""
    f = tmp_path / "my8.toml"
    f.write_text(
        toml(
            robots=ROB + 'body = "point"\n', target=target("line", start="[-3.0, 0.0]", velocity="[1.0, 0.0]")
        )
    )
    s = S.resolve(str(f), duration=5.0)
    assert s.warnings and all(w.startswith("my8.toml: ") for w in s.warnings)
    copy = tmp_path / "run" / "scenario.toml"
    copy.parent.mkdir()
    copy.write_text(S.to_toml(s.raw, origin=s.label))
    again = S.load(copy)
    assert again == s and again.warnings == s.warnings and again.label == "my8.toml"
