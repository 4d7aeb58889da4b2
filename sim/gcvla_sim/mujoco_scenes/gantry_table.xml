<!-- The tabletop world shared by every suite (included by tabletop.xml and
     clutter.xml, which add the cubes): physics options, the table, the
     target pad and the tray, the 4-DoF gantry with its parallel gripper,
     the three cameras and the actuators. Frame and sizes are gcvla_sim's
     kinematic world's (sim/README.md): metres, z up, the table top at
     z = 0 over x, y in [-0.3, 0.3], the robot and the head camera at -y.
     Why each number is what it is: sim/mujoco/README.md. -->
<mujoco>
  <compiler angle="radian" autolimits="true"/>
  <!-- 2 ms steps, 25 per control tick (20 Hz, LIBERO's rate). Elliptic
       friction cones with impratio 10: a squeezed cube does not creep out
       of the fingers. -->
  <option timestep="0.002" gravity="0 0 -9.81" cone="elliptic"
          impratio="10" integrator="Euler"/>
  <size nconmax="200" njmax="600"/>
  <visual>
    <global offwidth="448" offheight="448"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.002" zfar="40"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35"
               specular="0 0 0"/>
  </visual>
  <default>
    <geom solref="0.01 1"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="finger">
      <geom type="box" size="0.004 0.009 0.025" pos="0 0 0.005" mass="0.03"
            friction="1.2 0.02 0.0001" condim="4" rgba="0.27 0.27 0.31 1"/>
    </default>
    <default class="cube">
      <geom type="box" size="0.02 0.02 0.02" mass="0.05"
            friction="0.5 0.005 0.0001" condim="4"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 2" dir="-0.3 0.5 -1"
           diffuse="0.5 0.5 0.5" specular="0 0 0" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="0 0 0.05"
          rgba="0.24 0.24 0.27 1"/>
    <geom name="table" type="box" pos="0 0 -0.025" size="0.3 0.3 0.025"
          friction="0.5 0.005 0.0001" rgba="0.65 0.49 0.33 1"/>
    <camera name="head" pos="0 -0.78 0.72" fovy="40"
            xyaxes="1 0 0 0 0.6877 0.7260"/>

    <!-- Pad and tray are placed per initial state (mocap bodies are fixed
         to the world during a step). The pad is paint: it has no contact,
         so a pushed cube slides onto it as onto the table. The tray is a
         solid 12 cm square, 2 cm high. -->
    <body name="pad" mocap="true" pos="0.15 0.15 0">
      <geom name="pad" class="visual" type="box" pos="0 0 0.001"
            size="0.05 0.05 0.001" rgba="0.16 0.69 0.27 1"/>
    </body>
    <body name="tray" mocap="true" pos="-0.15 0.15 0">
      <geom name="tray" type="box" pos="0 0 0.01" size="0.06 0.06 0.01"
            friction="0.8 0.005 0.0001" rgba="0.91 0.91 0.89 1"/>
    </body>

    <!-- The gantry: x and y carriages, a z slide and a yaw wrist whose
         frame origin is the grasp point (between the fingertips' mid-height
         and 2 cm above their tips), so the four joint positions are the
         effector's x, y, z and yaw. The column and carriages carry no
         collision geometry. -->
    <body name="gantry_x">
      <joint name="x" type="slide" axis="1 0 0" range="-0.28 0.28"/>
      <inertial pos="0 0 0.9" mass="0.5" diaginertia="0.01 0.01 0.01"/>
      <body name="gantry_y">
        <joint name="y" type="slide" axis="0 1 0" range="-0.28 0.28"/>
        <inertial pos="0 0 0.9" mass="0.5" diaginertia="0.01 0.01 0.01"/>
        <body name="gantry_z">
          <joint name="z" type="slide" axis="0 0 1" range="0 0.35"/>
          <inertial pos="0 0 0.5" mass="0.3" diaginertia="0.01 0.01 0.001"/>
          <body name="wrist">
            <joint name="yaw" type="hinge" axis="0 0 1" armature="0.001"/>
            <geom name="column" class="visual" type="box" pos="0 0 0.45"
                  size="0.012 0.012 0.4" mass="0.05"
                  rgba="0.59 0.59 0.62 1"/>
            <geom name="palm" type="box" pos="0 0 0.04"
                  size="0.05 0.015 0.01" mass="0.2"
                  rgba="0.43 0.43 0.47 1"/>
            <camera name="wrist_left" pos="-0.045 -0.04 0.025" fovy="75"
                    xyaxes="0.8838 -0.0000 0.4679 -0.1983 0.9058 0.3745"/>
            <camera name="wrist_right" pos="0.045 -0.04 0.025" fovy="75"
                    xyaxes="0.8838 0.0000 -0.4679 0.1983 0.9058 0.3745"/>
            <site name="grasp" pos="0 0 0" size="0.002" group="3"/>
            <!-- Each finger slides inward from 4 cm off the axis; the
                 joint position is how far (0 open, 0.034 shut). -->
            <body name="finger_left" pos="-0.04 0 0">
              <joint name="finger_left" type="slide" axis="1 0 0"
                     range="0 0.034"/>
              <geom name="finger_left" class="finger"/>
            </body>
            <body name="finger_right" pos="0.04 0 0">
              <joint name="finger_right" type="slide" axis="-1 0 0"
                     range="0 0.034"/>
              <geom name="finger_right" class="finger"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Position servos as affine general actuators: force = kp (ctrl - q)
       - kv qdot + bias, clipped to forcerange. The z servo's bias, 5.984 N,
       carries the 0.61 kg below the z slide (gantry_z 0.3 + column 0.05 +
       palm 0.2 + fingers 2 x 0.03) against gravity, so the gripper does
       not sag; a grasped cube's weight is what the servo's stiffness
       feels. -->
  <actuator>
    <general name="x" joint="x" gainprm="10000" biastype="affine"
             biasprm="0 -10000 -250" forcerange="-40 40"/>
    <general name="y" joint="y" gainprm="10000" biastype="affine"
             biasprm="0 -10000 -250" forcerange="-40 40"/>
    <general name="z" joint="z" gainprm="10000" biastype="affine"
             biasprm="5.984 -10000 -160" forcerange="-40 40"/>
    <general name="yaw" joint="yaw" gainprm="5" biastype="affine"
             biasprm="0 -5 -0.16" forcerange="-2 2"/>
    <general name="finger_left" joint="finger_left" gainprm="300"
             biastype="affine" biasprm="0 -300 -6" ctrlrange="0 0.034"
             forcerange="-8 8"/>
    <general name="finger_right" joint="finger_right" gainprm="300"
             biastype="affine" biasprm="0 -300 -6" ctrlrange="0 0.034"
             forcerange="-8 8"/>
  </actuator>
</mujoco>
