"""``python -m gpcbf_gym.cli``: the ``gpcbf-gym`` command."""
from . import main

raise SystemExit(main())
