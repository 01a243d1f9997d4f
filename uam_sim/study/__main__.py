"""``python -m uam_sim.study``: the same as ``uam-study``."""
from uam_sim.study.cli import main

raise SystemExit(main())
