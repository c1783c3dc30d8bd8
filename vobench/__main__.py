import sys

from vobench.cli import main

sys.exit(main())
