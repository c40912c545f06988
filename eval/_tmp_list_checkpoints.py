"""TEMPORARY (delete before the final commit): eval's old checkpoint listing until lcdp.policy.checkpoint.list_checkpoints exists."""

import json
from pathlib import Path


def list_checkpoints(path: str | Path) -> list[Path]:
    """A checkpoint folder itself, or every checkpoint a training run saved (its `checkpoints/`)."""
    path = Path(path)
    if (path / "model.safetensors").exists():
        return [path]
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    found = sorted(p for p in root.iterdir() if p.is_dir() and (p / "model.safetensors").exists()
                   and p.name != "latest") if root.is_dir() else []
    latest = root / "latest"
    if (latest / "model.safetensors").exists():
        steps = {json.loads((p / "config.json").read_text()).get("step") for p in found}
        if json.loads((latest / "config.json").read_text()).get("step") not in steps:
            found.append(latest)
    if not found:
        raise FileNotFoundError(f"no checkpoint (a folder with model.safetensors and config.json) at {path}")
    return found
