"""How demonstrations are generated: `DatagenSettings`, the one definition of every datagen setting.

Each field is a `knob` (lcdp/settings.py). From these fields come the `lcdp datagen TASK` options and
their help (`flag`), the keys of a sweep's `data:` section (`sweep`: "axis" for the data scale `n`, a
value or a list, one dataset each; "always" for a key always written on the sweep's `lcdp datagen`
line; True for one written when it differs from the default) and that line itself. Adding a datagen
option is adding a field here (`generate` takes it by its name). The task, --out and --quiet are
written out in datagen/cli.py.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from lcdp.settings import knob


@dataclass
class DatagenSettings:
    """The settings of one `lcdp datagen` run (see the module docstring); a sweep's `data:` section is one."""

    n: int = knob(48, "number of successful demos wanted, split evenly over the modes (sweep: the data scales, a "
                      "value or a list)", flag=True, sweep="axis")
    seed: int = knob(0, "first episode seed", flag=True, sweep="always")
    workers: int = knob(1, "simulation processes", flag=True, sweep="always")
    execution_noise: float = knob(0.0, "DART: execute the expert's commanded position with correlated noise of this "
                                       "standard deviation (m) and record the unperturbed command, so demos show "
                                       "recoveries", flag=True, sweep=True, metavar="STD")
    noise_tau: float = knob(0.5, "correlation time of --execution-noise (s)", flag=True, metavar="S")
    images: bool = knob(True, "the cameras' images (without them: a state-only dataset, much faster)", flag=True, sweep=True)


def sweep_keys(cls=None) -> list[str]:
    """The keys of a sweep's `data:` section."""
    return [f.name for f in fields(cls or DatagenSettings) if f.metadata.get("sweep")]


def generate_options(settings: DatagenSettings) -> dict:
    """The settings `generate` takes as keywords (all but the number of demos)."""
    return {f.name: getattr(settings, f.name) for f in fields(settings) if f.name != "n"}
