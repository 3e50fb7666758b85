"""``python -m stackrl.experiments.toys sweep ...``: the older spelling of ``stackrl toy-sweep``
(the commands that made the committed results in ``results/toys`` use it)."""

import sys

from stackrl.experiments.toys.cli import cmd_toy_sweep

args = sys.argv[1:]
if args[:1] != ["sweep"]:
    print(
        "usage: python -m stackrl.experiments.toys sweep [stackrl toy-sweep flags]", file=sys.stderr
    )
    raise SystemExit(2)
raise SystemExit(cmd_toy_sweep(args[1:]))
