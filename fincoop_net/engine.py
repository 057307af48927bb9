"""The plant of a scenario's ``[world] engine``: ours (plant.BuiltinPlant), or IR-SIM as an
independent judge (plant_irsim.IrsimPlant). Both run the same Guard (docs/plant.md)."""

from __future__ import annotations

from fincoop_net.plant import ENGINES, BuiltinPlant, Plant

__all__ = ["ENGINES", "make_plant"]


def make_plant(scn) -> Plant:
    """The plant of ``[world] engine``: ours, or IR-SIM as an independent judge."""
    if scn.world_engine == "irsim":
        from fincoop_net.plant_irsim import IrsimPlant  # only here: IR-SIM is a heavy import

        return IrsimPlant(scn)
    return BuiltinPlant(scn)
