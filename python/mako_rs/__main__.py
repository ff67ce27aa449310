import sys

from mako_rs.cli import main

sys.exit(main())
