import sys

from textile_mjx.cli import main

sys.exit(main())
