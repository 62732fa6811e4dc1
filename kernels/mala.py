"""MALA update kernels: RMSProp statistics, Langevin proposal with contact switching, Metropolis.

Schedules are evaluated on the device from the step counter ``step[0]`` so that a whole
optimizer step can be captured once in a CUDA graph and replayed.
"""

import warp as wp


@wp.func
def schedule(base: float, decay: float, period: int, step: int) -> float:
    return base * wp.pow(decay, float(step // period))


@wp.kernel
def batch_mean_square(grad: wp.array2d(dtype=float), inv_batch: float, out: wp.array2d(dtype=float)):
    """out[r, k] += g^2 inv_batch, r = 0 (one statistic for the batch: the public code's) or the
    chain b (one per chain: ``out`` has a row per chain and ``inv_batch`` is 1)."""
    b, k = wp.tid()
    g = grad[b, k]
    wp.atomic_add(out, wp.min(b, out.shape[0] - 1), k, g * g * inv_batch)


@wp.kernel
def rmsprop_update(mean_sq: wp.array2d(dtype=float), mu: float, step: wp.array(dtype=int), ema: wp.array2d(dtype=float), ema_hat: wp.array2d(dtype=float)):
    """v = mu v + (1 - mu) mean_b(g^2); v_hat = v / (1 - mu^(k+1)) (bias-corrected); per row."""
    r, k = wp.tid()
    v = mu * ema[r, k] + (1.0 - mu) * mean_sq[r, k]
    ema[r, k] = v
    ema_hat[r, k] = v / (1.0 - wp.pow(mu, float(step[0] + 1)))
    mean_sq[r, k] = 0.0


@wp.kernel
def langevin_proposal(
    pose: wp.array2d(dtype=float),
    grad: wp.array2d(dtype=float),
    ema_hat: wp.array2d(dtype=float),
    step: wp.array(dtype=int),
    seed: int,
    step_size: float,
    step_decay: float,
    step_period: int,
    temperature: float,
    temp_decay: float,
    temp_period: int,
    noise: float,
    hand_dim: int,
    lower: wp.array(dtype=float),
    upper: wp.array(dtype=float),
    clamp: int,
    new_pose: wp.array2d(dtype=float),
):
    """x' = x - s g / (sqrt(v) + eps) + noise sqrt(2 s T / (sqrt(v) + eps)) xi, joints clamped
    (v: ``ema_hat`` row 0 for every chain, or the chain's own row)."""
    b, k = wp.tid()
    n = step[0]
    s = schedule(step_size, step_decay, step_period, n)
    T = schedule(temperature, temp_decay, temp_period, n)
    pre = wp.sqrt(ema_hat[wp.min(b, ema_hat.shape[0] - 1), k]) + 1.0e-6
    state = wp.rand_init(seed + n * 7919, b * pose.shape[1] + k)
    xi = wp.randn(state)
    x = pose[b, k] - s * grad[b, k] / pre + noise * wp.sqrt(2.0 * s * T / pre) * xi
    j = k % hand_dim - 9
    if clamp != 0 and j >= 0:
        x = wp.clamp(x, lower[j], upper[j])
    new_pose[b, k] = x


@wp.kernel
def switch_contacts(
    contacts: wp.array2d(dtype=int),
    step: wp.array(dtype=int),
    seed: int,
    temp_decay: float,
    temp_period: int,
    switch_prob: float,
    switch_max: float,
    n_candidates: int,
    new_contacts: wp.array2d(dtype=int),
):
    """Each contact is redrawn with probability min(switch_prob sqrt(T / T0), switch_max)."""
    b, j = wp.tid()
    n = step[0]
    ratio = schedule(1.0, temp_decay, temp_period, n)  # T / T0
    p = wp.min(switch_prob * wp.sqrt(ratio), switch_max)
    state = wp.rand_init(seed + n * 7919 + 104729, b * contacts.shape[1] + j)
    c = contacts[b, j]
    if wp.randf(state) < p:
        c = wp.randi(state, 0, n_candidates)
    new_contacts[b, j] = c


@wp.kernel
def metropolis(
    energy: wp.array(dtype=float),
    new_energy: wp.array(dtype=float),
    terms: wp.array2d(dtype=float),
    new_terms: wp.array2d(dtype=float),
    pose: wp.array2d(dtype=float),
    new_pose: wp.array2d(dtype=float),
    grad: wp.array2d(dtype=float),
    new_grad: wp.array2d(dtype=float),
    contacts: wp.array2d(dtype=int),
    new_contacts: wp.array2d(dtype=int),
    step: wp.array(dtype=int),
    seed: int,
    temperature: float,
    temp_decay: float,
    temp_period: int,
    force: int,
    hard_cols: wp.array(dtype=int),
    hard_limit: float,
    accepted: wp.array(dtype=int),
    rejected_nonfinite: wp.array(dtype=int),
):
    """Accept the proposal with probability min(1, exp((E - E') / T)); never a non-finite one.

    Hard limit (``hard_limit`` > 0): a proposal whose unweighted term ``hard_cols[i]`` exceeds
    both ``hard_limit`` and the current state's value is rejected outright (a state already
    beyond the limit may only move toward it), like the joint clamp for joint limits.
    """
    b = wp.tid()
    e_new = new_energy[b]
    ok = wp.isfinite(e_new)
    for k in range(new_pose.shape[1]):
        if not (wp.isfinite(new_pose[b, k]) and wp.isfinite(new_grad[b, k])):
            ok = False
    if not ok:
        wp.atomic_add(rejected_nonfinite, 0, 1)
        return
    if force == 0 and hard_limit > 0.0 and wp.isfinite(energy[b]):
        for i in range(hard_cols.shape[0]):
            t = hard_cols[i]
            if new_terms[b, t] > wp.max(hard_limit, terms[b, t]):
                return
    accept = force != 0 or not wp.isfinite(energy[b])
    if not accept:
        T = schedule(temperature, temp_decay, temp_period, step[0])
        state = wp.rand_init(seed + step[0] * 7919 + 7, b)
        accept = wp.randf(state) < wp.exp((energy[b] - e_new) / T)
    if accept:
        wp.atomic_add(accepted, 0, 1)
        energy[b] = e_new
        for t in range(terms.shape[1]):
            terms[b, t] = new_terms[b, t]
        for k in range(pose.shape[1]):
            pose[b, k] = new_pose[b, k]
            grad[b, k] = new_grad[b, k]
        for j in range(contacts.shape[1]):
            contacts[b, j] = new_contacts[b, j]


@wp.kernel
def advance(step: wp.array(dtype=int)):
    step[0] = step[0] + 1
