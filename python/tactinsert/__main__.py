import sys

from tactinsert.cli import main

sys.exit(main())
