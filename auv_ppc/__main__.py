import sys

from auv_ppc.cli import main

sys.exit(main())
