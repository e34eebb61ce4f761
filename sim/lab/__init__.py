"""The lab: the controller flown against the plant in lockstep (``experiment``), the thesis's chapter 8 studies
built on it (``studies``), aerodynamic identification from flight logs (``aero_id``) and the command-line tools
of the lab (``cli``: trim, aero, experiment, experiments). Nothing here runs in real time or talks to a vehicle."""
