<?xml version="1.0" encoding="UTF-8"?>
<!-- SROS2 access control for the reach_ca nodes: who may publish and subscribe what.
     Relative names resolve in the profile's ns (set ns to a vehicle's namespace, e.g. /uav1);
     ~/x is the node's private name (/<ns>/<node>/x). docs/ros.md, "Who may talk to whom",
     has the commands that turn this file into a keystore's signed permissions. -->
<policy version="0.2.0">
  <enclaves>
    <!-- the avoider: odometry and tracks in, the control-set tube out -->
    <enclave path="/reach_ca/avoider">
      <profiles>
        <profile ns="/" node="avoider">
          <!-- the only publisher of control_set: a controller flies what arrives there -->
          <topics publish="ALLOW">
            <topic>control_set</topic>
            <topic>control_set/shape</topic>
            <topic>control_set/feedback</topic>
            <topic>~/tubes</topic>
            <topic>diagnostics</topic>
            <topic>~/transition_event</topic>
          </topics>
          <!-- the ego estimate, the tracks, and the commands flown (its wind estimate) -->
          <topics subscribe="ALLOW">
            <topic>odom</topic>
            <topic>intruders</topic>
            <topic>cmd</topic>
          </topics>
          <!-- its lifecycle (docs/ros.md, Lifecycle) -->
          <services reply="ALLOW">
            <service>~/change_state</service>
            <service>~/get_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_transition_graph</service>
          </services>
          <!-- every node: its log and its parameter changes -->
          <topics publish="ALLOW">
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <!-- every node may run on sim time (use_sim_time) -->
          <topics subscribe="ALLOW">
            <topic>clock</topic>
          </topics>
          <!-- every node: its parameter services and type descriptions -->
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- the simulator, standing in for the estimator and the tracker; on a vehicle the estimator's and the tracker's enclaves publish odom and intruders instead -->
    <enclave path="/reach_ca/sim">
      <profiles>
        <profile ns="/" node="sim">
          <!-- the world: the estimate, the tracks (as a tracker would), the truth, the clock -->
          <topics publish="ALLOW">
            <topic>odom</topic>
            <topic>intruders</topic>
            <topic>truth/ego</topic>
            <topic>truth/intruders</topic>
            <topic>clock</topic>
          </topics>
          <!-- the controller's command -->
          <topics subscribe="ALLOW">
            <topic>cmd</topic>
          </topics>
          <!-- every node: its log and its parameter changes -->
          <topics publish="ALLOW">
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <!-- every node may run on sim time (use_sim_time) -->
          <topics subscribe="ALLOW">
            <topic>clock</topic>
          </topics>
          <!-- every node: its parameter services and type descriptions -->
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- the controller: flies inside the avoider's sets -->
    <enclave path="/reach_ca/mpc">
      <profiles>
        <profile ns="/" node="mpc">
          <!-- the only publisher of cmd -->
          <topics publish="ALLOW">
            <topic>cmd</topic>
            <topic>diagnostics</topic>
          </topics>
          <!-- the estimate and the tube it flies inside -->
          <topics subscribe="ALLOW">
            <topic>odom</topic>
            <topic>control_set</topic>
            <topic>control_set/shape</topic>
            <topic>control_set/feedback</topic>
          </topics>
          <!-- every node: its log and its parameter changes -->
          <topics publish="ALLOW">
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <!-- every node may run on sim time (use_sim_time) -->
          <topics subscribe="ALLOW">
            <topic>clock</topic>
          </topics>
          <!-- every node: its parameter services and type descriptions -->
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <!-- an operator's or a recorder's process (the demo's recorder node; ~ names are its own) -->
    <enclave path="/reach_ca/monitor">
      <profiles>
        <profile ns="/" node="recorder">
          <!-- reads everything (recording, RViz, Foxglove, the demo's recorder); publishes nothing the nodes act on -->
          <topics subscribe="ALLOW">
            <topic>odom</topic>
            <topic>intruders</topic>
            <topic>truth/ego</topic>
            <topic>truth/intruders</topic>
            <topic>control_set</topic>
            <topic>control_set/shape</topic>
            <topic>control_set/feedback</topic>
            <topic>avoider/tubes</topic>
            <topic>cmd</topic>
            <topic>diagnostics</topic>
            <topic>clock</topic>
            <topic>rosout</topic>
            <topic>parameter_events</topic>
            <topic>avoider/transition_event</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>rosout</topic>
            <topic>parameter_events</topic>
          </topics>
          <!-- an operator: unpause the sim, tune the avoider, drive its lifecycle -->
          <services request="ALLOW">
            <service>sim/set_parameters</service>
            <service>avoider/get_parameters</service>
            <service>avoider/set_parameters</service>
            <service>avoider/change_state</service>
            <service>avoider/get_state</service>
          </services>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
