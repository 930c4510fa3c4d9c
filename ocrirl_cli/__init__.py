"""The `ocrirl` command line: parsing, progress and display. No mathematics lives here."""

import os

# Before numpy is imported: numpy asks the kernel for transparent huge pages on every large array
# (madvise), and where the kernel compacts memory synchronously to find them the first touch of
# fresh memory stalls (on the 2-core benchmark machine a 320 MB array took 3.4 s instead of
# 0.14 s; docs/performance.md). Set NUMPY_MADVISE_HUGEPAGE=1 to keep numpy's default.
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
