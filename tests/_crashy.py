"""A job for the process-isolation test: it kills its own process (a native abort) on one item."""

import os


def job(item):
    if item == "boom":
        os.abort()
    return 2 * item
