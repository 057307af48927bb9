"""``python -m fincoop_net.bench [step]``."""

import sys

from fincoop_net.bench.cli import main

sys.exit(main(sys.argv[1:]))
