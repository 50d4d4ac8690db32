"""Vehicle model of thesis ch. 3: kinematics, M, D, g(eta), thrusters, outfits.

Pure math: no file access here (the TOML loader is in ``dpreplay.config``)."""

from dpreplay.model.params import Outfit, ThrusterParams, VehicleModel, with_outfits

__all__ = ["Outfit", "ThrusterParams", "VehicleModel", "with_outfits"]
