"""The inspector's review in a browser: a local HTTP server, its JSON API and the page it serves."""
