"""What every benchmark returns, and a timer. A figure is printed against a
baseline measured in the same run (the machine is shared and noisy: the ratio
holds, the absolute time does not)."""
import time
from dataclasses import dataclass


@dataclass
class Figure:
    name: str
    value: float
    unit: str
    baseline_name: str = ""
    baseline_value: float = float("nan")
    target: str = ""
    lower_is_better: bool = True

    def line(self):
        text = f"{self.name}: {self.value:.4g} {self.unit}"
        if self.baseline_name:
            ratio = self.value / self.baseline_value if self.baseline_value else float("nan")
            text += (f"  | baseline {self.baseline_name}: {self.baseline_value:.4g} {self.unit}"
                     f"  (ratio {ratio:.3g}, {'lower' if self.lower_is_better else 'higher'} is better)")
        if self.target:
            text += f"  | target {self.target}"
        return text


def best_time(fn, repeat=3):
    """Best wall time of ``repeat`` calls (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best
