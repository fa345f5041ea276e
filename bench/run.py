"""Every benchmark, one JSON document: ``.venv/bin/python bench/run.py [--quick]``.

Each section comes from its module's ``run(quick)`` (clip, bake, textured, write, render, sizes,
instances, sggx); timings are medians of several runs with their reference measured in the same
process, as ratios.
``--quick`` (CI's smoke check, < 1 minute) runs small sizes once; nothing asserts on time.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

SECTIONS = ("clip", "bake", "textured", "write", "render", "sizes", "instances", "sggx")


def run(quick: bool = False, only=None) -> dict:
    import importlib

    import numpy as np

    out = {"date": datetime.date.today().isoformat(), "quick": quick,
           "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                       "python": platform.python_version(), "numpy": np.__version__},
           "seconds": {}}
    for name in only or SECTIONS:
        t0 = time.perf_counter()
        out[name] = importlib.import_module(f"bench.{name}").run(quick)
        out["seconds"][name] = round(time.perf_counter() - t0, 2)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes, one run each (< 1 minute)")
    p.add_argument("--only", nargs="+", choices=SECTIONS, help="run only these sections")
    args = p.parse_args(argv)
    print(json.dumps(run(args.quick, args.only), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
