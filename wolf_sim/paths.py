"""Where the repository's bundled assets live."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ASSETS_DIR = REPO_ROOT / "assets"
QUADROTOR_XML = ASSETS_DIR / "quadrotor.xml"
MODELS_DIR = ASSETS_DIR / "models"
