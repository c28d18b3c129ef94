"""The command line: ``etverify COMMAND``, one module per command, each a client of the
public API (argparse in, text and JSON out)."""

from ._main import build_parser as build_parser
from ._main import main as main
