<mujoco model="quadrotor_forward">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.55 0.55 0.55" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
  </visual>
  <asset>
    <material name="body" rgba="0.2 0.2 0.25 1"/>
    <material name="prop_ccw" rgba="0.1 0.5 0.9 0.6"/>
    <material name="prop_cw" rgba="0.9 0.4 0.1 0.6"/>
    <material name="ground" rgba="0.62 0.64 0.6 1"/>
  </asset>
  <worldbody>
    <geom name="ground" type="plane" size="100 100 0.1" material="ground"/>
    <body name="vehicle" pos="0 0 1" quat="1 0 0 0">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="1" fullinertia="0.015 0.015 0.027 0 0 0"/>
      <geom name="hull" type="box" size="0.05999093932 0.05999093932 0.03" material="body" mass="0"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <geom name="arm0" type="capsule" fromto="0 0 0 0.1414 0.1414 0" size="0.008" material="body" mass="0"/>
      <site name="prop0" pos="0.1414 0.1414 0" zaxis="0 0 1" size="0.01"/>
      <geom name="rotor0" type="cylinder" pos="0.1414 0.1414 0.02" zaxis="0 0 1" size="0.06999 0.004" material="prop_cw" mass="0" contype="0" conaffinity="0"/>
      <geom name="arm1" type="capsule" fromto="0 0 0 -0.1414 0.1414 0" size="0.008" material="body" mass="0"/>
      <site name="prop1" pos="-0.1414 0.1414 0" zaxis="0 0 1" size="0.01"/>
      <geom name="rotor1" type="cylinder" pos="-0.1414 0.1414 0.02" zaxis="0 0 1" size="0.06999 0.004" material="prop_ccw" mass="0" contype="0" conaffinity="0"/>
      <geom name="arm2" type="capsule" fromto="0 0 0 -0.1414 -0.1414 0" size="0.008" material="body" mass="0"/>
      <site name="prop2" pos="-0.1414 -0.1414 0" zaxis="0 0 1" size="0.01"/>
      <geom name="rotor2" type="cylinder" pos="-0.1414 -0.1414 0.02" zaxis="0 0 1" size="0.06999 0.004" material="prop_cw" mass="0" contype="0" conaffinity="0"/>
      <geom name="arm3" type="capsule" fromto="0 0 0 0.1414 -0.1414 0" size="0.008" material="body" mass="0"/>
      <site name="prop3" pos="0.1414 -0.1414 0" zaxis="0 0 1" size="0.01"/>
      <geom name="rotor3" type="cylinder" pos="0.1414 -0.1414 0.02" zaxis="0 0 1" size="0.06999 0.004" material="prop_ccw" mass="0" contype="0" conaffinity="0"/>
      <camera name="onboard" pos="0.07 0 0" xyaxes="0 -1 0 -0 -0 1" fovy="73.73979529" resolution="640 480"/>
    </body>
  </worldbody>
  <actuator>
    <general name="motor0" site="prop0" gear="0 0 1 0 0 0.016" dyntype="filter" dynprm="0.03" gaintype="fixed" gainprm="1" biastype="none" ctrlrange="0 6"/>
    <general name="motor1" site="prop1" gear="0 0 1 0 0 -0.016" dyntype="filter" dynprm="0.03" gaintype="fixed" gainprm="1" biastype="none" ctrlrange="0 6"/>
    <general name="motor2" site="prop2" gear="0 0 1 0 0 0.016" dyntype="filter" dynprm="0.03" gaintype="fixed" gainprm="1" biastype="none" ctrlrange="0 6"/>
    <general name="motor3" site="prop3" gear="0 0 1 0 0 -0.016" dyntype="filter" dynprm="0.03" gaintype="fixed" gainprm="1" biastype="none" ctrlrange="0 6"/>
  </actuator>
  <sensor>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accel" site="imu"/>
  </sensor>
  <keyframe>
    <key name="hover" qpos="0 0 1 1 0 0 0" ctrl="2.4525 2.4525 2.4525 2.4525" act="2.4525 2.4525 2.4525 2.4525"/>
  </keyframe>
</mujoco>
