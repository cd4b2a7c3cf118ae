"""The test plugin (no tests here): a formulation module as a researcher writes it, which
the ``plugin_file`` fixture (``tests/conftest.py``) writes outside the repository."""

from __future__ import annotations

import textwrap

__all__ = ["PLUGIN_FORMULATION", "PLUGIN_SOURCE"]

#: The formulation the test plugin registers.
PLUGIN_FORMULATION = "shifted-baseline"
#: A plugin module as a researcher writes it, outside the repository and installed nowhere:
#: the paper's baseline under another name, with a setting of its own.
PLUGIN_SOURCE = textwrap.dedent(
    """
    from dataclasses import dataclass

    from scp_dzone.errors import SettingsError
    from scp_dzone.formulations import register
    from scp_dzone.formulations.paper_baseline import PaperBaseline
    from scp_dzone.formulations.tracking import TrackingSettings


    @dataclass(frozen=True, kw_only=True)
    class ShiftedSettings(TrackingSettings):
        shift: float = 0.0

        def __post_init__(self):
            super().__post_init__()
            if not isinstance(self.shift, float) or self.shift < 0:
                raise SettingsError("shift", self.shift, "must be a float >= 0")


    @register
    class Shifted(PaperBaseline):
        \"\"\"The paper's baseline under another name (a test plugin).\"\"\"

        name = "shifted-baseline"
        Settings = ShiftedSettings
    """
)
