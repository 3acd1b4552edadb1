"""Flying a plan on a vehicle over the link (gcs.link): the flight, its options, recorder and report."""
