# Override: leave the built-in controller out; a controller of your own (on the host or another machine) connects
# to the router (tcp/<docker host>:7447) and takes the node name 'controller', e.g.
#   python nodes/controller_template.py --run kundur --connect tcp/127.0.0.1:7447
# Every service resolves the controller as kind 'external' (HIL_CONTROLLER=external, as `hil run --controller
# external`): the clock waits for yours to be alive, the recorder does not wait for final stats a foreign node
# does not send.
x-external: &external
  HIL_CONTROLLER: external

services:
  controller:
    profiles: ["disabled"]
  recorder:
    environment: *external
  tsa:
    environment: *external
  fdne:
    environment: *external
  emt:
    environment: *external
  viewer:
    environment: *external
