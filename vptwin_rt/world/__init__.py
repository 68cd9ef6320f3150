"""The rig and the proxy-real world: MuJoCo bimanual Piper tabletop, six task families, scripted demos.

Modules: rig (workspace + arms + camera), objects (catalog), families (placements, layouts, splits), sim
(Simulator), ik (Pinocchio DLS), outcomes (success checks), driver (RobotDriver protocol), proxy_real
(ProxyRealWorld), demos (scripted operators), record (episodes -> MCAP logs).
"""
