"""acevis: affordance-driven next-best-view planning for grasping (ACE-NBV), with full logging."""

__version__ = "0.1.0"
