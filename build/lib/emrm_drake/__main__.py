import sys

from emrm_drake.cli import main

sys.exit(main())
