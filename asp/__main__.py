"""`python -m asp ...` runs the asp command (torchrun needs a module)."""

from asp.cli import main

main()
