"""REST routes split out of server.app by resource."""
