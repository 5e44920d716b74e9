import sys

from services.orchestrator.node import main

sys.exit(main())
