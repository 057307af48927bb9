"""Run tests/test_cli.py under the oldest and the newest Typer that pyproject.toml allows.

    python scripts/check_typer.py [--versions 0.26.0 0.29.5] [--all] [--keep DIR]

Each version gets a virtual environment that sees the installed packages
(``--system-site-packages``) with only Typer installed over them, so the rest of the
project is the same in every run. The test suite runs under the installed Typer only; run
this after changing the CLI or the pin, and widen the pin in pyproject.toml only after it
passed under the new bound. ``--all`` also runs the tests that start a run (marked net).
Prints one line per version and exits non-zero if any failed.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def typer_bounds() -> tuple[str, str | None]:
    """(lowest allowed, exclusive upper bound or None) from pyproject.toml's dependency."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (spec,) = [d for d in deps if re.match(r"typer\b", d)]
    low = re.search(r">=\s*([\w.]+)", spec)
    high = re.search(r"<\s*([\w.]+)", spec)
    if low is None:
        raise SystemExit(f"pyproject.toml: {spec!r} has no lower bound")
    return low.group(1), high.group(1) if high else None


def newest_allowed(high: str | None) -> str:
    """The newest Typer on the index below ``high`` (pip's own resolver answers)."""
    spec = f"typer<{high}" if high else "typer"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--dry-run",
            "--ignore-installed",
            "--no-deps",
            "--report",
            "-",
            "-q",
            spec,
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    import json

    return json.loads(out)["install"][0]["metadata"]["version"]


def check(version: str, base: Path, all_tests: bool) -> tuple[bool, str]:
    env_dir = base / f"typer-{version}"
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(env_dir)], check=True)
    py = env_dir / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", f"typer=={version}"], check=True)
    made = time.monotonic() - t0
    argv = [str(py), "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests" / "test_cli.py")]
    if not all_tests:
        argv += ["-m", "not net"]
    env = {"PYTHONPATH": str(ROOT), "PATH": f"{env_dir / 'bin'}:/usr/bin:/bin"}
    r = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=ROOT)
    tail = (r.stdout.strip().splitlines() or [""])[-1]
    return r.returncode == 0, f"typer {version}: {tail} (environment {made:.1f} s)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--versions", nargs="+", help="Typer versions (default: pyproject's lowest and newest)")
    ap.add_argument("--all", action="store_true", help="also the tests that start runs (net)")
    ap.add_argument("--keep", help="make the environments here and keep them")
    args = ap.parse_args()
    if args.versions:
        versions = args.versions
    else:
        low, high = typer_bounds()
        versions = [low if low.count(".") == 2 else f"{low}.0", newest_allowed(high)]
    ok = True
    with tempfile.TemporaryDirectory(prefix="fincoop-typer-") as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        for v in versions:
            passed, line = check(v, base, args.all)
            ok &= passed
            print(("ok    " if passed else "FAIL  ") + line, flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
