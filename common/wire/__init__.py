"""The zenoh wire of the rollout service: messages (schema), their msgpack form (codec), key expressions
(keys) and session options (session). See DESIGN.md §5."""
