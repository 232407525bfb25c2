"""The REST client of a remote service (`nerfslam submit`, `nerfslam results`): client.rest. It imports nothing
of the service (server/, worker/), so it runs where only the engine and httpx are installed."""
