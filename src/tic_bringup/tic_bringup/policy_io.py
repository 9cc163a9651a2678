"""tic_msgs/PolicyParameters <-> tic_pilco policies (the fields are tic_pilco's Policy.to_fields)."""

from __future__ import annotations

from tic_msgs.msg import PolicyParameters
from tic_pilco.policies import check_horizon, policy_from_fields

_FIELDS = ("policy_type", "state_dim", "action_dim", "theta", "action_lower", "action_upper",
           "state_offset", "state_scale", "seed")


def policy_to_msg(policy, state_names) -> PolicyParameters:
    fields = policy.to_fields() if hasattr(policy, "to_fields") else {
        "policy_type": policy.kind.value, "state_dim": policy.state_dim, "action_dim": policy.action_dim,
        "action_lower": policy.action_lower.tolist(), "action_upper": policy.action_upper.tolist(),
        "seed": policy.seed}
    msg = PolicyParameters()
    for key, value in fields.items():
        if key in _FIELDS:
            setattr(msg, key, value)
    msg.state_names = list(state_names)
    if len(msg.state_names) != msg.state_dim:
        raise ValueError(f"{len(msg.state_names)} state names for a policy of state_dim {msg.state_dim}")
    return msg


def policy_from_msg(msg: PolicyParameters, horizon: int | None = None):
    """Rebuild the policy; raises ValueError naming what is wrong with the message.

    horizon: the goal's, checked against a policy of fixed length (a schedule has one row per step)."""
    fields = {key: getattr(msg, key) for key in _FIELDS}
    for key in ("theta", "action_lower", "action_upper", "state_offset", "state_scale"):
        fields[key] = list(fields[key])
    try:
        policy = policy_from_fields(fields)
    except (KeyError, TypeError) as error:
        raise ValueError(f"malformed PolicyParameters ({error}); policy_type={msg.policy_type!r}") from error
    if horizon is not None:
        check_horizon(policy, horizon)
    return policy
