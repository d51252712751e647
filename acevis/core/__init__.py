"""Pure compute: geometry, TSDF, grasps, views, the model, policies and the closed loop.

Nothing here imports a simulator, a viewer or a file format.
"""
