import sys

from services.motion.node import main

sys.exit(main())
