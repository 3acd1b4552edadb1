"""One router per resource: missions, jobs, plans, vehicles, flights, scans/maps, stream."""
