import sys

from anchortools.cli import main

sys.exit(main())
