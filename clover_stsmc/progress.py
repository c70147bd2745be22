"""Progress bars that appear only on runs long enough to need them."""

from __future__ import annotations

import sys

from tqdm import tqdm


class Progress:
    """Callable progress(k, n); hidden for runs under a second and when quiet."""

    def __init__(self, desc: str, quiet: bool = False):
        self.desc, self.quiet, self.bar = desc, quiet, None

    def __call__(self, k: int, n: int):
        if self.quiet:
            return
        if self.bar is None:
            self.bar = tqdm(total=n, desc=self.desc, delay=1.0, file=sys.stderr, leave=False, unit="step")
        self.bar.update(k - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()
