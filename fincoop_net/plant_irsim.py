"""The bodies run by IR-SIM (``[world] engine = "irsim"``): an independent judge of the plant.

The builtin plant's interface (``poses``, ``apply``, ``collisions``, ``close``) over an IR-SIM
2.x environment built from the scenario: IR-SIM integrates the bodies and flags contacts with
its own geometry. Kinematics, integration error, limits, collisions and the headless set-up:
docs/plant.md, "The IR-SIM plant".
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile

import numpy as np

from fincoop_net.core import bodies
from fincoop_net.plant import Guard

_irsim = None


def _import_irsim():
    """Import IR-SIM once, without its backend probing printing or changing the backend."""
    global _irsim
    if _irsim is None:
        import matplotlib

        before = matplotlib.get_backend()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            import irsim
        if matplotlib.get_backend().lower() != before.lower():
            matplotlib.use(before)
        _irsim = irsim
    return _irsim


# IR-SIM's limits sit this far above ours, so float rounding at a limit is not a clip.
_LIMIT_SLACK = 1e-9


def _limit(x: float | None) -> float:
    return math.inf if x is None else float(x) * (1.0 + _LIMIT_SLACK) + 1e-12


class IrsimPlant:
    """The swarm's bodies in an IR-SIM environment. See the module docstring for its limits."""

    def __init__(
        self, scn, *, walls: bool = True, collision_mode: str = "unobstructed", guarded: bool = True
    ) -> None:
        irsim = _import_irsim()
        import yaml

        self.n = int(scn.n)
        self.kinematics = scn.kinematics
        if self.kinematics not in ("single-integrator", "unicycle"):
            raise ValueError(f"IrsimPlant: unknown kinematics {self.kinematics!r}")
        self.dt = 1.0 / float(scn.rate)
        initial = np.asarray(scn.initial, dtype=float).reshape(self.n, 2)
        headings = np.asarray(scn.headings, dtype=float).reshape(self.n)
        # A point body is judged against obstacles and walls with radius r, as the builtin
        # judge does; its overlaps with other robots are not contacts (partners() drops them).
        self.point = scn.body == "point"
        self.radius = radius = float(scn.radius)

        max_speed = scn.params.max_speed
        if self.kinematics == "unicycle":
            model = "diff"
            hi = np.array([_limit(max_speed), _limit(scn.max_turn_rate)])
        else:
            model = "omni"
            hi = np.array([_limit(max_speed), _limit(max_speed)])
        self._vel_max = hi

        (x0, y0), (x1, y1) = scn.workspace.min, scn.workspace.max
        robot = {
            "kinematics": {"name": model, "noise": False},
            "shape": {"name": "circle", "radius": radius},
            "vel_max": hi.tolist(),
            "vel_min": (-hi).tolist(),
        }
        obstacles = [
            {"shape": {"name": "circle", "radius": float(o.radius)}, "state": [*map(float, o.center), 0.0]}
            for o in scn.obstacles
        ]
        self.n_obstacles = len(obstacles)
        if walls:
            # four slabs outside the box, each as thick as the box is wide: a body that
            # crosses the boundary overlaps one, however far it has gone
            t = float(max(x1 - x0, y1 - y0))
            for ax, ay, bx, by in (
                (x0 - t, y0 - t, x0, y1 + t),
                (x1, y0 - t, x1 + t, y1 + t),
                (x0 - t, y0 - t, x1 + t, y0),
                (x0 - t, y1, x1 + t, y1 + t),
            ):
                slab = [[ax, ay], [bx, ay], [bx, by], [ax, by]]
                obstacles.append({"shape": {"name": "polygon", "vertices": slab}, "state": [0.0, 0.0, 0.0]})
        config = {
            "world": {
                "width": float(x1 - x0),
                "height": float(y1 - y0),
                "offset": [float(x0), float(y0)],
                "step_time": self.dt,
                "collision_mode": collision_mode,
                "control_mode": "auto",
            },
            "robot": [
                {**robot, "state": [float(x), float(y), float(th)]}
                for (x, y), th in zip(initial, headings, strict=True)
            ],
            "obstacle": obstacles or None,
        }
        with tempfile.TemporaryDirectory(prefix="fincoop-irsim-") as tmp:
            path = os.path.join(tmp, "world.yaml")
            with open(path, "w") as f:
                yaml.safe_dump(config, f)
            self.env = irsim.make(path, headless=True, display=False, log_level="ERROR", log_file=None)
        self._robots = list(self.env.robot_list)
        if len(self._robots) != self.n:
            raise RuntimeError(f"IR-SIM built {len(self._robots)} robots for {self.n}")
        if abs(self.env.step_time - self.dt) > 1e-12:
            raise RuntimeError(f"IR-SIM step_time {self.env.step_time} != scenario dt {self.dt}")
        self._ids = [r.id for r in self._robots]
        obstacle_objs = list(self.env.obstacle_list)
        self._kind = {r.id: f"robot {i}" for i, r in enumerate(self._robots)}
        for k, o in enumerate(obstacle_objs):
            self._kind[o.id] = f"obstacle {k}" if k < self.n_obstacles else "wall"
        self._closed = False
        self.guard = Guard(scn)
        # guarded=False: IR-SIM's own judge alone, a body driven into whatever it is told
        # (tests of its collision flags); a plant of a run is always guarded
        self.guarded = guarded
        self.applied = np.zeros((self.n, 2))

    def poses(self) -> np.ndarray:
        return np.array([r.state[:3, 0] for r in self._robots], dtype=np.float64)

    def apply(self, cmds: np.ndarray, dt: float) -> None:
        if abs(dt - self.dt) > 1e-9 * self.dt:
            raise ValueError(f"IrsimPlant steps by the scenario's dt {self.dt}, not {dt}")
        # our limits first (plant.Guard): IR-SIM would clip a command beyond its own, and
        # nothing in it stops a body driven into an obstacle; the guard predicts each step
        # with our kinematics (the same arc IR-SIM integrates)
        cmds = np.asarray(cmds, dtype=np.float64).reshape(self.n, 2)
        if self.guarded:
            before = [tuple(p) for p in self.poses().tolist()]
            limited = self.guard.limit(cmds)
            uni = self.kinematics == "unicycle"
            after = [bodies.advance(p, a, b, dt, uni) for p, (a, b) in zip(before, limited, strict=True)]
            for i in self.guard.unsafe(before, after):
                limited[i] = (0.0, 0.0)
            cmds = np.array(limited, dtype=np.float64).reshape(self.n, 2)
        self.applied = cmds
        if self.kinematics == "single-integrator":
            th = np.array([r.state[2, 0] for r in self._robots])
            c, s = np.cos(th), np.sin(th)
            body = np.stack([c * cmds[:, 0] + s * cmds[:, 1], -s * cmds[:, 0] + c * cmds[:, 1]], axis=1)
        else:
            body = cmds
        over = np.flatnonzero((np.abs(body) > self._vel_max).any(axis=1))
        if over.size:
            i = int(over[0])
            raise ValueError(
                f"IrsimPlant: robot {i} command {cmds[i].tolist()} is beyond the scenario's limits "
                f"({self._vel_max.tolist()} in IR-SIM's frame); IR-SIM would clip it"
            )
        self.env.step([b.reshape(2, 1) for b in body], action_id=self._ids)
        for r in self._robots:
            r.trajectory.clear()  # IR-SIM keeps every state for plotting; nothing here plots

    def collisions(self) -> np.ndarray:
        if self.point:
            return np.array([bool(p) for p in self.partners()], dtype=bool)
        return np.array([bool(r.collision_flag) for r in self._robots], dtype=bool)

    def partners(self) -> list[list[str]]:
        """What each robot overlaps after the last apply, as IR-SIM found it: "robot j",
        "obstacle k" (the scenario's order) or "wall" (robots only for disk bodies)."""
        out = []
        for r in self._robots:
            kinds = {self._kind.get(o.id, str(o.name)) for o in r.collision_obj}
            if self.point:
                kinds = {k for k in kinds if not k.startswith("robot ")}
            out.append(sorted(kinds))
        return out

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.env.end(ending_time=0.0)

    def __enter__(self) -> IrsimPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
