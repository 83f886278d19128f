import sys

from polysim.cli import main

sys.exit(main())
