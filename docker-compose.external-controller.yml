# Override: leave the built-in controller out; a controller of your own (on the host or another machine) connects
# to the router (tcp/<docker host>:7447) and takes the node name 'controller', e.g.
#   python nodes/controller_template.py --run kundur --connect tcp/127.0.0.1:7447
services:
  controller:
    profiles: ["disabled"]
