<!-- A 6-DoF arm with position servos written the MuJoCo 2.2 way: `position` actuators with kp
     (2000 at the three large joints, 500 at the wrist), ctrlrange ±2π, and the servos' damping
     as joint damping. Gravity on, implicit integrator, tip site `fingertip`. Written for the
     offbpg reach task's tests. -->
<mujoco model="servo_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicit" gravity="0 0 -9.81"/>
  <size njmax="60" nconmax="30"/>
  <default>
    <joint damping="60" armature="0.1"/>
    <geom rgba="0.55 0.6 0.75 1"/>
    <position ctrllimited="true" ctrlrange="-6.2832 6.2832"/>
    <default class="wrist">
      <joint damping="15" armature="0.02"/>
      <position kp="500"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.1" rgba="0.85 0.85 0.85 1"/>
    <body name="base" pos="0 0 0">
      <geom name="base" type="cylinder" size="0.08 0.06" pos="0 0 0.06" mass="5"/>
      <body name="shoulder_link" pos="0 0 0.12">
        <joint name="shoulder_pan" axis="0 0 1" range="-3.1 3.1"/>
        <geom name="shoulder_link" type="cylinder" size="0.06 0.05" pos="0 0 0.05" mass="3"/>
        <body name="upper_arm" pos="0 0 0.1">
          <joint name="shoulder_lift" axis="0 1 0" range="-2.0 2.0"/>
          <geom name="upper_arm" type="capsule" fromto="0 0 0 0.38 0 0" size="0.045" mass="3.5"/>
          <body name="forearm" pos="0.38 0 0">
            <joint name="elbow" axis="0 1 0" range="-2.8 2.8"/>
            <geom name="forearm" type="capsule" fromto="0 0 0 0.34 0 0" size="0.035" mass="2"/>
            <body name="wrist_1" pos="0.34 0 0">
              <joint name="wrist_1" class="wrist" axis="0 1 0" range="-3 3"/>
              <geom name="wrist_1" type="capsule" fromto="0 0 0 0.07 0 0" size="0.03" mass="0.6"/>
              <body name="wrist_2" pos="0.07 0 0">
                <joint name="wrist_2" class="wrist" axis="1 0 0" range="-3 3"/>
                <geom name="wrist_2" type="capsule" fromto="0 0 0 0.06 0 0" size="0.03" mass="0.5"/>
                <body name="wrist_3" pos="0.06 0 0">
                  <joint name="wrist_3" class="wrist" axis="0 0 1" range="-3 3"/>
                  <geom name="tool" type="capsule" fromto="0 0 0 0.06 0 0" size="0.02" mass="0.2"/>
                  <site name="fingertip" pos="0.07 0 0" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="target" mocap="true" pos="0.4 0 0.5">
      <geom name="target" type="sphere" size="0.02" contype="0" conaffinity="0" rgba="0.9 0.2 0.2 0.6"/>
    </body>
  </worldbody>
  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" kp="2000"/>
    <position name="shoulder_lift" joint="shoulder_lift" kp="2000"/>
    <position name="elbow" joint="elbow" kp="2000"/>
    <position name="wrist_1" joint="wrist_1" class="wrist"/>
    <position name="wrist_2" joint="wrist_2" class="wrist"/>
    <position name="wrist_3" joint="wrist_3" class="wrist"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 -0.6 1.4 0.6 0 0" ctrl="0 -0.6 1.4 0.6 0 0"/>
  </keyframe>
</mujoco>
