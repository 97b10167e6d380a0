"""The paper's grains as numbers: the defaults of `[grains]`, `system.polydispersity` and
`system.dumbbell_fraction`, and of the functions that take them. No JAX here, so that modules
that only read or draw files (`io.lammps_data`, the figures) import without it; `bodies`
re-exports every name."""

#: moment-of-inertia prefactors `I = c m r^2` of one disk or lobe
INERTIA_PREFACTOR = {"disk": 0.5, "sphere": 0.4}
#: the default prefactor: the paper's 2D grains, 1/2 m r^2 (the one source of
#: `grains.inertia`'s default and of the functions that take an `inertia`)
INERTIA = "disk"
#: the paper's areal density rho_A of every grain, kg/m^2 (the one source of
#: `grains.areal_density`'s default and of the functions that take an `areal_density`)
AREAL_DENSITY = 20.0
#: the paper's grains, the one source of the defaults of `[grains]`, `system.polydispersity`,
#: `system.dumbbell_fraction` and of the functions that make grains (`random_insertion`,
#: `lattice_atoms`): mean disk and lobe diameters (m), diameters uniform in [1-p, 1+p] x the
#: mean, half of the grains dumbbells
DISK_DIAMETER = 0.01
LOBE_DIAMETER = 0.007
POLYDISPERSITY = 0.1
DUMBBELL_FRACTION = 0.5
