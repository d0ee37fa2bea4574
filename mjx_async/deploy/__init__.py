"""The robot-side runner (``mjx-async deploy``): NumPy + MuJoCo only, never JAX.

Modules:

* ``messages``: the typed messages between the parts: ``RobotState``, ``JointCommand``,
  ``Plan``, and the plan checks (``check_plan``);
* ``geometry``: NumPy pose features and SE(3) log used by the observation and the planner;
* ``observation``: ``ObservationBuilder``, the student observation of ``envs.observations``
  (proprioception, 25-step history, time index, cached plan, plan-time error);
* ``policy``: ``check_policy``, which refuses a policy file of another robot or layout;
* ``clock``: ``RealClock`` (wall time) and ``SimClock`` (simulated time shared with the
  plan-source threads, so a fast-mode run is deterministic);
* ``kinematics``: C MuJoCo forward kinematics of the G1 keypoints;
* ``planner_sim``: the env's planner model (eqs. 1-3) over a motion clip, in NumPy;
* ``sources``: plan sources behind one interface, each in its own thread: the planner
  simulator, MCAP replay, and a ZeroMQ network source;
* ``robots``: robot interfaces: the in-process C MuJoCo robot; ``unitree_dds``: Unitree
  SDK2 LowCmd / LowState over DDS (optional extra ``deploy``) and a MuJoCo bridge;
* ``safety``: start-up ramp, joint-target and torque clamps, hold pose;
* ``runner``: the 50 Hz loop with the plan cache, the watchdog and the log;
* ``log``: the streaming MCAP log;
* ``sim2sim``: the sim-to-sim report; ``cli``: the ``deploy`` and ``bench deploy`` commands.

Importing this package imports nothing.
"""
