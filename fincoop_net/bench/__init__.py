"""Benchmarks and baseline comparisons (not tests): numbers, the machine, and the command.

    fincoop bench [--quick] [--json FILE] [--markdown FILE]   # everything (docs/benchmarks.md)
    python -m fincoop_net.bench step                           # per-robot step time only

Sections (``cli.run_bench``), one module each:
- step, batch (timing): one robot's step (every per-robot law) against the number of
             obstacles; the vectorised swarm (fincoop_net.batch) in robot-steps per second,
             and its agreement with the per-robot simulator on every built-in;
- baselines (laws): every law of core/baselines.py on the same scenarios and time step, with
             settling time, steady errors, collisions and our law's ratio against each;
- runtime (runtime): ``fincoop run`` subprocesses (N robot processes at several rates):
             tick-to-swarm latency, missed ticks, the raw Zenoh round trip of the same run,
             start-up, memory;
- safety (safety): inter-robot safety, ours against ORCA and a barrier-certificate QP.

config holds BenchConfig, report turns the results into tables, findings and files.
"""
