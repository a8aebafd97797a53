import sys

from rosam.cli import console

sys.exit(console())
