"""A plain jitted optax step for the PAE overfitting tests (the commands train with ``training.fit``)."""

from __future__ import annotations

import jax
import optax


def adam_step(loss_fn, optimizer: optax.GradientTransformation):
    """Jitted step(params, opt_state, batch) -> (params, opt_state, {loss, aux...}) for a training-style loss."""

    @jax.jit
    def step(params, opt_state, batch):
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, None)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, dict(aux, loss=loss)

    return step
