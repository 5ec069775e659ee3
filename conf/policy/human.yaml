# The Human row: the demonstrations' own laps are its closed-loop data; trains nothing (algo=none).
_target_: mpcil.policies.HumanPolicy
action: ${action.name}
lap: 0                     # the lap replayed when the policy is queried state by state
