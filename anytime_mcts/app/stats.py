"""The statistics the app reports: confidence intervals of means and of paired differences."""

from __future__ import annotations

import math
import statistics


def ci95(values: list[float]) -> float:
    """Half-width of the 95% confidence interval of the mean (Student t); 0 for one value."""
    n = len(values)
    if n < 2:
        return 0.0
    from scipy.stats import t  # scipy's import is a few hundred ms: only when asked

    return float(t.ppf(0.975, n - 1)) * statistics.stdev(values) / math.sqrt(n)
