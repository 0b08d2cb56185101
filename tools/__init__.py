"""Tools around the service, outside it: the end-to-end demo (``cadence demo``), the HTTP demo client and the load test.

    python -m tools.demo [demo-output]                          the whole story (what ``make demo`` runs)
    python -m tools.demo_client demo-output/service             the HTTP walk-through with plots
    python -m tools.loadtest --clients 32 --duration 30         32 closed-loop clients against a server it starts
"""
