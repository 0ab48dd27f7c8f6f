"""Identification of a robot's closed loop from its recorded runs (``density-planner
identify``): :mod:`.recordings` reads bags into runs of tracking errors against their timed
references, :mod:`.fitting` fits the identified controller and its disturbance model and
measures both on held-out runs, :mod:`.report` writes the robot file, the table and the
plot."""
