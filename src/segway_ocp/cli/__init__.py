"""The command lines: one module per job and the shared flags (``common``); the only users of argparse."""
