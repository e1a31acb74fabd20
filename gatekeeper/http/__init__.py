"""The daemon's web page and HTTP API (docs/http.md): OctoPrint-style `/api/...` with `X-Api-Key`.

keys.py holds the named API keys, auth.py decides who a request is and what it may do,
api.py answers the JSON API (the queue, a job, overrides, the printer), octoprint.py the
requests slicers send to an OctoPrint host, events.py the live event stream, and server.py
runs it all on aiohttp in a thread of the daemon.
"""
