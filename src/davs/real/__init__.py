"""The real robot: deploy a sim-trained policy on a UR10e pair with a RealSense D435.

Modules (each importable on its own; only :mod:`~davs.real.ur`, :mod:`~davs.real.realsense`
and :mod:`~davs.real.perception` need the ``real`` extra: ur-rtde, pyrealsense2, OpenCV):

* :mod:`~davs.real.interfaces`: ``Arm``, ``RGBDCamera``, ``Rig``, frames and intrinsics;
* :mod:`~davs.real.config`: the rig's TOML config (shipped example ``ur10e_d435.toml``);
* :mod:`~davs.real.transforms`: frames, UR poses, pitch/yaw -> perceiver TCP pose;
* :mod:`~davs.real.perception`: green rim -> SOI, heat map, FOV crop, blue cube;
* :mod:`~davs.real.safety`: the one safety layer;
* :mod:`~davs.real.env`: ``RealCubeBagEnv`` (the sim env's spaces);
* backends :mod:`~davs.real.ur`, :mod:`~davs.real.realsense`, :mod:`~davs.real.sim`, and the
  ur-rtde fake :mod:`~davs.real.fake_ur`;
* :mod:`~davs.real.deploy`: ``davs deploy``.
"""
