"""`python tests/run_cli.py ARGS`: the `mbgen` command with the toy stages of toy_stages.py registered."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import toy_stages  # noqa: E402

from mbgen.cli import main  # noqa: E402

toy_stages.register()
main()
