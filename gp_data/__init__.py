"""gp_data: GarmentCode garments -> garment-particle datasets."""
from .config import BuildConfig
from .errors import GarmentError, GPDataError

__version__ = "0.1.0"
__all__ = ["BuildConfig", "GPDataError", "GarmentError", "__version__"]
