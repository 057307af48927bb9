"""Benchmarks and baseline comparisons (not tests): numbers, the machine, and the command.

    fincoop bench [--quick] [--json FILE] [--markdown FILE]   # everything (docs/benchmarks.md)
    python -m fincoop_net.bench step                           # per-robot step time only

One module a section (``cli.run_bench`` runs them): timing (step, batch), laws (every law of
core/baselines.py), runtime (``fincoop run`` subprocesses), safety (ours against ORCA and
BC-QP), profile (the robot-tick profile); config holds BenchConfig, report the tables,
findings and files.
"""
