import sys

from services.gateway.node import main

sys.exit(main())
