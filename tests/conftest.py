"""Test set-up: the shared helpers (`app_helpers`, `mcap_dialects`) import from any test folder."""

import sys
from pathlib import Path

# Tests are imported by file (`--import-mode=importlib`), so test files in different folders may
# share a name; the helper modules beside this file are found through sys.path.
sys.path.insert(0, str(Path(__file__).resolve().parent))
