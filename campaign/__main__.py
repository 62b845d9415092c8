"""`python -m campaign …`: see campaign/cli.py."""

import os

# one BLAS thread per process: the campaign's parallelism is its worker processes (Dask's
# nanny does the same for the workers it starts)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .cli import main  # noqa: E402

raise SystemExit(main())
