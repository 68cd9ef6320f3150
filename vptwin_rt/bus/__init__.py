"""The runtime bus: VPTwin components exchange typed messages over Eclipse Zenoh.

Every sample carries one protobuf message of a registry topic: key `vptwin/<session>/<topic>`, encoding
`application/protobuf;<schema name>`, attachment a binary stamp (`bus.session.Stamp`: log time, sequence
number, publisher id and start epoch, phase). Episodes are framed by their metadata: an `/episode/meta` sample
with phase "start" opens one, phase "end" (carrying the final outcome) closes it. Sessions bind loopback only
and never multicast-scout, unless told otherwise.
"""
