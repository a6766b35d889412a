import sys

from crl.bench import main

sys.exit(main())
