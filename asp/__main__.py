"""`python -m asp ...` runs the asp command (torchrun needs a module)."""

import os

from asp.cli import main

main()
if "TORCHELASTIC_RUN_ID" in os.environ or "LOCAL_RANK" in os.environ:
    from asp.learn.distributed import exit_rank

    exit_rank(0)
