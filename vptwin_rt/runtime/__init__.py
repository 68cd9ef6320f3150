"""The runtime over Zenoh: components as separate processes (nodes) behind queryables, started by `vptwin up`.

Nodes talk only over the bus, with the logs' own protobuf payloads under registry keys. A request or reply is a
*batch*: registry (topic, message) pairs, the same channels a log would hold (`wire.py`). Each node holds a
liveliness token (`topics.node_token`) while it runs, so a client or the supervisor sees a death at once.
"""
