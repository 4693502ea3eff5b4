"""The operator console (thesis figs. 4.8 and 4.9): :mod:`~msplab.console.core` holds the state
and commands, :mod:`~msplab.console.server` serves them as a web page on 127.0.0.1."""
