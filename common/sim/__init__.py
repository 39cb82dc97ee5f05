"""The driving world (SUMO traffic + our ego, routes and rules) and the gymnasium env that wraps it."""
