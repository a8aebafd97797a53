import sys

from rosam.cli import main

sys.exit(main())
