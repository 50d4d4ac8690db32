"""One module per ``dpreplay`` command: its options, one library call, and its
answer printed through ``_output`` (text, or ``--json``). ``cli.py`` loads a
command's module only when that command runs."""
