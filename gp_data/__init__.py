"""gp_data: GarmentCode garments -> garment-particle datasets."""
from gp_data.config import BuildConfig
from gp_data.errors import GarmentError, GPDataError

__version__ = "0.1.0"
__all__ = ["BuildConfig", "GPDataError", "GarmentError", "__version__"]
