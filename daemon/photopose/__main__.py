import sys

from photopose.cli import main

sys.exit(main())
