"""Drake model files (SDF, YAML scenarios) as the `lcdp` package of `package.xml`."""

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent


def scenario_path(name: str) -> Path:
    path = MODELS_DIR / "scenarios" / f"{name}.yaml"
    if not path.exists():
        raise FileNotFoundError(f"no scenario file {path}")
    return path
