"""`vda`: the command line (vda/cli.py)."""
