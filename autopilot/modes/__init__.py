"""The flight modes, one module each, as PX4's navigator and flight tasks: takeoff, land, loiter
(hold and goto), mission, rtl, orbit, follow_target, offboard, manual (POSCTL, ALTCTL,
STABILIZED). `base` has what they share; the commander owns them and switches between them."""
