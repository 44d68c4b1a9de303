"""The web console: one offline page and its WebSocket, served in the daemon's loop.

Imported only when ``[web]`` is enabled (``robotd --web [HOST:]PORT``). :mod:`.address` and
:mod:`.protocol` are pure (the listen address, access rules, the wire format); :mod:`.server`
is the shell that moves bytes between pages and the daemon's command port; ``static/`` is the
page itself, plain HTML, CSS and JavaScript modules with no build step.
"""
