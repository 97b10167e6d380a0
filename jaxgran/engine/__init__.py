"""Time loops over the core's step: chunks under `lax.scan` with checked neighbor lists
(`simulation.simulate`), vmapped batches (`batch.simulate_batch`) and differentiable windows
(`gradients`). Imports only `core`."""
