"""The physics: state pytrees, the contact law, rigid dumbbells, the intruder, the forces of
one step (and their native CPU kernel), neighbor lists and the velocity-Verlet step
(docs/model.md). Imports nothing else of jaxgran."""
