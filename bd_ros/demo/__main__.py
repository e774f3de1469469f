"""``python -m bd_ros.demo``: the same as ``bd-demo``."""
import sys

from bd_ros.demo.run import main

sys.exit(main())
