"""LWA4 obstacle-avoidance library: robot model, distances, objectives, controller, simulation.

Pure math over Pinocchio and coal: nothing here imports viser or does I/O beyond reading
the packaged URDF.
"""
