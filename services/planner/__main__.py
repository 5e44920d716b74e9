import sys

from services.planner.node import main

sys.exit(main())
