"""What one ``fincoop bench`` run measures: BenchConfig and its two presets."""

from __future__ import annotations

from dataclasses import dataclass, field

from fincoop_net.bench.laws import K_GRID


@dataclass(frozen=True)
class BenchConfig:
    """What one ``fincoop bench`` run measures. ``quick()`` and ``full()`` are the two presets."""

    scenarios: tuple[str, ...] = (
        "paper-ring5",
        "formation-square4",
        "static-complete6",
        "waypoints-path5",
        "lemniscate-ring8",
    )
    duration: float | None = None  # override the baseline scenarios' durations (s)
    step_obstacles: tuple[int, ...] = (3, 10, 30)
    step_number: int = 3000
    step_repeat: int = 5
    batch_sizes: tuple[int, ...] = (10, 100, 1000)
    batch_ticks: int = 300
    batch_obstacles: int = 10
    check_ticks: int = 300  # batch vs per-robot agreement, on every built-in
    k_grid: tuple[float, ...] = K_GRID
    runtime: bool = True
    runtime_robots: tuple[int, ...] = (5, 20, 50, 100)
    runtime_rates: tuple[float, ...] = (20.0, 50.0, 100.0)
    runtime_duration: float = 5.0
    # inter-robot safety: ours vs ORCA vs barrier-certificate QP (bench/safety.py)
    safety_scenarios: tuple[str, ...] = (
        "stress-swap8",
        "stress-rotate6",
        "stress-ring12",
        "stress-gap3",
        "stress-dense30",
        "paper-ring5",
        "formation-square4",
        "static-complete6",
        "waypoints-path5",
        "lemniscate-ring8",
    )
    # the stress set (bench/stress_set.py): ours, ORCA and BC-QP on these seeds; none by default
    stress_seeds: tuple[int, ...] = ()
    stress_duration: float | None = None  # override the stress layouts' 60 s
    quick: bool = False
    command: str = "fincoop bench"
    extra: dict = field(default_factory=dict)

    @classmethod
    def full(cls, **kw) -> BenchConfig:
        return cls(**kw)

    @classmethod
    def quick_preset(cls, **kw) -> BenchConfig:
        base = dict(
            scenarios=("paper-ring5", "formation-square4", "static-complete6"),
            duration=15.0,
            step_number=1000,
            step_repeat=3,
            batch_ticks=60,
            check_ticks=150,
            k_grid=(0.05, 0.5, 5.0, 50.0),
            runtime_robots=(5,),
            runtime_rates=(50.0,),
            runtime_duration=3.0,
            safety_scenarios=("stress-swap8",),
            quick=True,
        )
        return cls(**(base | kw))
