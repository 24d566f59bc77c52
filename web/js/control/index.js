/* The control page (index.html): who controls, the live camera and map, the session and its phases,
 * teleop, the robot's state. Each part is a module of this folder; this one wires them and runs the
 * pollers, which stand aside while the live stream pushes the same. */
import { poll } from "../auth.js";
import { openStream } from "../stream.js";
import { loadControl, loadTargetClasses, wireButtons } from "./buttons.js";
import { loadCalibration, loadCamera, showCamera, wireCamera } from "./camera.js";
import { drawMap, loadMap, wireMap } from "./map.js";
import { loadPlan, showPlan } from "./phases.js";
import { loadState, renderState, showFault, wireRobot } from "./robot.js";
import { loadConfig, stopJog, wireTeleop } from "./teleop.js";
import { afterCommands, ui } from "./ui.js";

/** What the live stream pushes, to the parts that show it. */
const STREAM = {
  state(data) {
    renderState(data);
    drawMap();
  },
  plan: showPlan,
  map(data) {
    ui.map = data;
    drawMap();
  },
  fault: showFault,
  frame: showCamera,
};

export function controlPage() {
  afterCommands(() => Promise.allSettled([loadPlan(), loadControl()]));
  wireButtons();
  wireRobot();
  wireTeleop();
  wireCamera();
  wireMap();
  return {
    start(generation) {
      ui.planSeen = false;
      ui.headTouched = false;
      loadConfig();
      loadTargetClasses();
      poll(generation, 60000, loadCalibration); // its age ticks on; a new calibration shows within a minute
      poll(generation, 2000, loadControl);
      poll(generation, 700, loadPlan);
      poll(generation, 500, loadState);
      poll(generation, 200, loadCamera); // about 5 frames a second
      poll(generation, 1000, loadMap);
      openStream(generation, STREAM);
    },
    stop() {
      stopJog(false);
    },
  };
}
