"""dpreplay: offline replay, analysis and tuning of ROV dynamic-positioning logs.

The reference system is the Merlin WR200 DP system (Knausgård, NTNU 2013).
Library entry points:

    from dpreplay.ingest import ingest_files
    from dpreplay.io.mcapio import load_run, save_run
    from dpreplay.replay import replay
"""

__version__ = "0.1.0"
