"""``python -m app.bench``: the same as ``tsvec bench``."""

import sys

from app.bench import bench_main

sys.exit(bench_main())
