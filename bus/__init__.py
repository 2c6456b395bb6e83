"""The wire: key expressions, message types, Zenoh sessions, liveliness, link impairments.

Modules: :mod:`bus.keys` (every key and protocol identifier, built and parsed), :mod:`bus.messages`
(one typed struct and JSON Schema per message, the decoder), :mod:`bus.session` (session
configuration and helpers), :mod:`bus.liveliness`, :mod:`bus.wake`, :mod:`bus.signals`,
:mod:`bus.impair` (the link models), :mod:`bus.intake` (a receiver's messages through them),
:mod:`bus.router` (the embedded router process) and
:mod:`bus.security` (credentials, access lists, TLS). It imports nothing else of ours.
"""
