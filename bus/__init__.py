"""The wire: key expressions, message types, Zenoh sessions, liveliness, link impairments.

Modules: :mod:`bus.keys` (every key and protocol identifier, built and parsed), :mod:`bus.messages`
(one typed struct and JSON Schema per message), :mod:`bus.decoder` (the checks of every incoming
message), :mod:`bus.inbox` (what a process's loop waits for: its FIFO feeds and the flags
callbacks set), :mod:`bus.session` (session configuration and helpers), :mod:`bus.liveliness`,
:mod:`bus.wake`, :mod:`bus.signals`, :mod:`bus.buslog`, :mod:`bus.joining`,
:mod:`bus.process` (the shell a role process, the plant or an agent, runs in),
:mod:`bus.impair` (the link models), :mod:`bus.link_intake` (a receiver's messages through them),
:mod:`bus.router` (the embedded router process) and
:mod:`bus.security` (credentials, access lists, TLS). It imports nothing else of ours.
"""
