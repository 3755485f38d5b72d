import sys

from vda.cli import main

sys.exit(main())
