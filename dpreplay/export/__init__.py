"""Recordings for viewers: Rerun (.rrd)."""
