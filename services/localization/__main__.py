import sys

from services.localization.node import main

sys.exit(main())
