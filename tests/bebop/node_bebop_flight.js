// A third-party client flies the emulator: node-bebop 0.6.0 (npm), unmodified.
//
// Run by tests/bebop_node.rs: node node_bebop_flight.js DISCOVERY_PORT C2D_PORT D2C_PORT
// (node-bebop ignores the handshake's c2d_port and uses its own option, so
// the test passes the emulator's port). Takes off, flies forward for a
// second at 40 %, stops, lands. Prints the flying states it saw; exits 0
// only if it saw the drone hover or fly and then land.
"use strict";
const bebop = require("node-bebop");

const [discoveryPort, c2dPort, d2cPort] = process.argv.slice(2).map(Number);
const drone = bebop.createClient({ ip: "127.0.0.1", discoveryPort, c2dPort, d2cPort });
const seen = [];
for (const state of ["takingOff", "hovering", "flying", "landing", "landed"]) {
  drone.on(state, () => {
    if (seen[seen.length - 1] !== state) seen.push(state);
  });
}

function finish(code) {
  console.log("node-bebop: states seen " + JSON.stringify(seen));
  process.exit(code);
}

setTimeout(() => finish(1), 40000);
drone.connect(() => {
  drone.takeOff();
  const airborne = setInterval(() => {
    if (!(seen.includes("hovering") || seen.includes("flying"))) return;
    clearInterval(airborne);
    drone.forward(40);
    setTimeout(() => {
      drone.stop();
      drone.land();
      setInterval(() => {
        if (seen[seen.length - 1] === "landed") finish(0);
      }, 100);
    }, 1000);
  }, 100);
});
