"""GEAL's model: PointNet++ MSG 3D branch, 2D branch on splatted depth renders, GAFM, CAM."""
from geal.models.config import GEALConfig
from geal.models.geal import GEAL
from geal.models import losses

__all__ = ["GEAL", "GEALConfig", "losses"]
