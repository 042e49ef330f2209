"""Where the tests find the checkout: REPO, the folder that holds agent/, runtime/, deploy/ and tests/."""
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
