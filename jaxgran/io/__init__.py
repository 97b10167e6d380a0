"""Files and formats: LAMMPS data files (`lammps_data`), atoms <-> state (`systems`), LAMMPS
dumps (`trajectory`), running LAMMPS itself on the same atoms (`lammps_run`), and the error
type of unusable inputs (`errors`). Imports `core` and `analysis` (a dump's per-atom stress)."""
