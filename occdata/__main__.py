import sys

from occdata.cli.main import main

sys.exit(main())
