"""Small systems and step loops shared by the tests (compiled once per shape)."""

import functools
import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran import integrate, native
from jaxgran.lammps_data import AtomData


def two_disks(relative_speed, d1=0.01, d2=0.011, gap=1e-7, offset_y=0.0, omega=(0.0, 0.0),
              types=(1, 1), box=(-0.05, 0.05, -0.05, 0.05)):
    """Two disks approaching head-on along x (or obliquely with `offset_y`)."""
    sep = 0.5 * (d1 + d2) + gap
    dy = offset_y
    dx = np.sqrt(sep**2 - dy**2)
    pos = np.array([[-dx / 2, -dy / 2], [dx / 2, dy / 2]])
    vel = np.array([[relative_speed / 2, 0.0], [-relative_speed / 2, 0.0]])
    return AtomData(ids=np.array([1, 2]), types=np.array(types), molecule=np.array([1, 2]),
                    position=pos, diameter=np.array([d1, d2]), velocity=vel,
                    omega=np.array(omega, float), box=box)


@functools.partial(jax.jit, static_argnames=("n", "observe"))
def fixed_list_run(state, system, lists, params, dt, n, observe):
    """`n` steps with fixed lists, returning `observe(state)` after every step."""

    def body(s, _):
        s = integrate.step(s, system, lists, params, dt)
        return s, observe(s)

    return jax.lax.scan(body, state, None, length=n)


def separation(state):
    d = state.particles.position[1] - state.particles.position[0]
    return jnp.sqrt(d @ d), state.particles.velocity[1, 0] - state.particles.velocity[0, 0]


def crossing_times(xi, dt):
    """Times at which a per-step overlap series (sample k = after step k + 1) first becomes
    positive and last returns to zero, by linear interpolation."""
    xi = np.asarray(xi)
    k = np.flatnonzero(xi > 0)
    a, b = k[0], k[-1]
    t_in = (a + (-xi[a - 1]) / (xi[a] - xi[a - 1])) * dt
    t_out = (b + 1 + xi[b] / (xi[b] - xi[b + 1])) * dt
    return t_in, t_out


def crowded_lattice(periodic_y: bool, params, dt: float, steps: int = 200):
    """A jammed lattice of disks and dumbbells with random velocities, `steps` steps on:
    walls (pushed 1.5e-4 m into the outer rows) and an intruder, or a box periodic in x and
    y. **Returns:** `(system, state, lists)`."""
    import jaxgran as jg

    walls = not periodic_y
    atoms = jg.lattice_atoms(lx=0.12, h=0.06, dumbbell_fraction=0.5, speed=1.0, seed=4,
                             spacing=0.98, polydispersity=0.01, lobe_diameter=0.01,
                             walls=walls, intruder=walls, intruder_diameter=0.02,
                             intruder_velocity=0.5)
    if walls:
        position = atoms.position.copy()
        wall = atoms.types == jg.systems.TYPE_WALL
        position[wall, 1] -= 1.5e-4 * np.sign(position[wall, 1])
        atoms = atoms.replace(position=position)
    system, state, _ = jg.from_atoms(atoms, periodic_y=periodic_y, intruder_velocity=0.5)
    state, lists, _, _ = jg.simulate(state, system, params, dt, steps, sample_every=100)
    return system, state, lists


def pushed_chain():
    """47 grains (14 dumbbells) on a lattice with 5 um gaps, the first 1 um ahead of a 2 cm
    intruder at 0.43 m/s: it pushes a chain of grains into each other. (At 0.5 m/s the
    intruder moves exactly the first gap in two steps, and the first overlap is ~0: the
    drag's derivative in D is then ill-conditioned, 1/sqrt(overlap).)
    **Returns:** `(system, state, lists, skin)`, the lists valid at the start."""
    import jaxgran as jg
    from jaxgran.simulation import default_skin, prepare

    system, state, _ = jg.from_atoms(pushed_chain_atoms(), 20.0, "disk",
                                     intruder_velocity=0.43)
    skin = default_skin(system)
    lists, state, _ = prepare(state, system, skin)
    return system, state, lists, skin


def pushed_chain_atoms():
    """The atoms of `pushed_chain` (for a data file)."""
    import jaxgran as jg

    return jg.lattice_atoms(lx=0.1001, h=0.04, dumbbell_fraction=0.3, intruder_diameter=0.02,
                            spacing=1.0005, polydispersity=0.0, speed=0.05, seed=5)


def study_module(path: str):
    """A study's script (`studies/...py`, not a package) imported from its file, under a name
    of its own so that two studies' modules never collide."""
    file = Path(__file__).parent.parent / path
    spec = importlib.util.spec_from_file_location(f"study_{file.parent.name}_{file.stem}", file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def export_every_platform(function, platform, targets, *args):
    """`jax.export.export` of a new jit of `function` at `args` for `platform`, every
    platform's branch traced (`native.EVERY_PLATFORM`: this process has CPUs only), the
    native `targets` allowed."""
    allow = [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
    every = native.EVERY_PLATFORM
    native.EVERY_PLATFORM = True
    try:
        return jax.export.export(jax.jit(lambda *a: function(*a)), platforms=(platform,),
                                 disabled_checks=allow)(*args)
    finally:
        native.EVERY_PLATFORM = every
