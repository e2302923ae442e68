<?xml version="1.0"?>
<!-- The closed loop: the controller and the mock plant, each with its shipped parameter file.
       ros2 launch orientation_controller closed_loop.launch.xml
       ros2 launch orientation_controller closed_loop.launch.xml namespace:=body1 \
           controller_params:=/path/to/my_gains.yaml
     Then publish one desired_pose (in the namespace, if one is given). -->
<launch>
  <arg name="namespace" default=""
       description="Namespace of both nodes and of their topics; empty for the root"/>
  <arg name="use_sim_time" default="false" description="Follow /clock instead of the wall clock">
    <choice value="true"/>
    <choice value="false"/>
  </arg>
  <arg name="controller_params"
       default="$(find-pkg-share orientation_controller)/config/orientation_controller.yaml"
       description="Parameter file of orientation_controller (gains, control_rate, ...)"/>
  <arg name="plant_params"
       default="$(find-pkg-share orientation_controller)/config/mock_plant.yaml"
       description="Parameter file of mock_plant"/>

  <node pkg="orientation_controller" exec="mock_plant" namespace="$(var namespace)"
        output="screen">
    <param from="$(var plant_params)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
  <node pkg="orientation_controller" exec="orientation_controller"
        namespace="$(var namespace)" output="screen">
    <param from="$(var controller_params)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
</launch>
