"""hil.wind: hub-height wind speed sources (pure numpy; see docs/wind.md).

``WindSource.from_config(dict)`` -> object with ``speed_mps(t_s)`` and ``series(t_end_s, dt_s)``:
mean speed or CSV record, plus IEC 61400-1 normal turbulence (Kaimal), plus events (ramp, step, IEC EOG, 1-cos gust).
"""
from .csv_source import CsvWind, load_wind_csv  # noqa: F401
from .events import eog_gust_mps, eog_speed_mps  # noqa: F401
from .source import WindSource  # noqa: F401
from .turbulence import (I_REF, KaimalTurbulence, integral_scale_m, kaimal_psd, sigma1_mps)  # noqa: F401
