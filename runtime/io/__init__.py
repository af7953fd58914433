"""Files in and out: configurations, scenarios, campaign files, recordings, atomic writes."""
