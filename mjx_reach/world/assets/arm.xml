<!--
  Planar 2-DOF reaching arm of Caligiore et al. (2010), iCub-like proportions.

  The arm moves on the horizontal plane z = 0: both hinges turn about the vertical axis, so
  gravity does no work and is switched off. Angles are in radians, measured counter-clockwise
  from the +x axis (the robot faces +y). The PD "muscles" are position actuators:
  torque = kp (EP - q) - kv dq/dt. The cup is fixed; the handle is a mocap body that the world
  places at one of the three handle sites of the cup (left, centre = facing the robot, right).
  Every dimension, mass and gain here is a choice the paper leaves open: see docs/world.md.
-->
<mujoco model="mjx_reach_arm">
  <compiler angle="radian" autolimits="true"/>
  <!-- timestep = control period / substeps, set by WorldConfig (default 50 ms / 5 = 10 ms).
       A 2-DOF limit problem converges in 1-2 Newton iterations: 4 is a safe cap and 2.5x
       cheaper in MJX than the default 100 (docs/world.md). -->
  <option timestep="0.01" gravity="0 0 0" integrator="implicitfast" iterations="4" ls_iterations="4"/>

  <default>
    <joint damping="0.02" armature="0.005"/>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/>
  </default>

  <worldbody>
    <light pos="0 0.2 1.2" dir="0 0 -1"/>
    <geom name="table" type="plane" pos="0 0.15 -0.05" size="0.5 0.5 0.01" rgba="0.9 0.9 0.85 1"/>
    <geom name="torso" type="box" pos="-0.12 -0.06 0.05" size="0.1 0.05 0.12" rgba="0.6 0.6 0.65 1"/>
    <!-- The eye sits above the shoulder and fixates the handle (the gaze reflex). -->
    <site name="eye" pos="0 0 0.30" size="0.015" rgba="0.1 0.1 0.1 1"/>

    <body name="upper_arm" pos="0 0 0">
      <joint name="shoulder" type="hinge" axis="0 0 1" range="-0.3 1.6"/>
      <geom name="upper_arm" type="capsule" fromto="0 0 0 0.15 0 0" size="0.022" mass="1.0"/>
      <body name="forearm" pos="0.15 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" range="0 2.4"/>
        <geom name="forearm" type="capsule" fromto="0 0 0 0.14 0 0" size="0.018" mass="0.6"/>
        <geom name="hand" type="sphere" pos="0.2 0 0" size="0.015" mass="0.2" rgba="0.95 0.75 0.6 1"/>
        <!-- The wrist, drawn only: the forearm's capsule ends at 0.14 m and the hand sits at 0.20 m,
             so pictures showed the hand floating. No mass (the forearm's mass, centre of mass and
             inertia compile bit for bit as without it), no contact bits and in no pair below (so it
             never collides), visual group 2; thinner than the hand, whose sphere covers its end.
             Declared after the hand, so the hand keeps its geom id; code finds geoms by name. -->
        <geom name="wrist" type="capsule" fromto="0.14 0 0 0.2 0 0" size="0.011" mass="0" contype="0" conaffinity="0" group="2"/>
      </body>
    </body>

    <body name="cup" pos="0.04 0.25 0">
      <geom name="cup" type="capsule" fromto="0 0 -0.04 0 0 0.04" size="0.025" rgba="0.3 0.5 0.9 1"/>
      <site name="handle_left" pos="-0.04 0 0" size="0.005"/>
      <site name="handle_centre" pos="0 -0.04 0" size="0.005"/>
      <site name="handle_right" pos="0.04 0 0" size="0.005"/>
    </body>
    <body name="handle" mocap="true" pos="0.08 0.25 0">
      <geom name="handle" type="capsule" fromto="0 0 -0.025 0 0 0.025" size="0.01" rgba="0.9 0.3 0.2 1"/>
    </body>
  </worldbody>

  <!-- Only these pairs collide, and only in contact_mode="mjx"; the geometric mode disables contacts. -->
  <contact>
    <pair geom1="hand" geom2="handle"/>
    <pair geom1="hand" geom2="cup"/>
  </contact>

  <actuator>
    <position name="shoulder" joint="shoulder" kp="12" kv="2.0" ctrlrange="-0.3 1.6"/>
    <position name="elbow" joint="elbow" kp="4" kv="0.8" ctrlrange="0 2.4"/>
  </actuator>
</mujoco>
