"""vptwin_rt."""
