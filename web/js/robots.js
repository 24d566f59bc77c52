/* The robot picker: one robot at a time, this app's own or another the router joins. The pick is kept in
 * localStorage; api.js sends the robot's commands to it. */
import { api } from "./api.js";
import { $, el, show } from "./dom.js";
import { toast } from "./toast.js";

export const robots = {
  list: [],

  /** The picked robot's id when it is not this app's own, else null. */
  get remote() {
    return api.robot;
  },

  /** GET /api/robots; the picker shows when there is more than one robot, or none of this app's own. */
  async load() {
    let reply;
    try {
      reply = await api.get("/api/robots", { quiet: true });
    } catch (_) {
      return; // an app that joins no router: its own robot only
    }
    this.list = reply.robots;
    const saved = localStorage.getItem("pepper-grasp.robot");
    const known = (id) => reply.robots.some((r) => r.robot_id === id);
    const chosen = saved && known(saved) ? saved : reply.local || (reply.robots[0] && reply.robots[0].robot_id);
    api.robot = chosen && chosen !== reply.local ? chosen : null;
    const picker = $("robot-picker");
    if (!picker) return;
    picker.replaceChildren(
      ...reply.robots.map((r) =>
        el("option", { value: r.robot_id, text: `${r.robot_id}${r.local ? " (here)" : ""}${r.reachable ? "" : " · unreachable"}` }),
      ),
    );
    picker.value = chosen || "";
    show("robot-picker", reply.robots.length > 1 || !reply.local);
    picker.onchange = () => {
      localStorage.setItem("pepper-grasp.robot", picker.value);
      location.reload(); // every poller, the stream and the panels start over for the robot picked
    };
    show("robot-login", Boolean(this.remote));
  },

  /** Log in to the picked robot with its own control token (its session token stays in this app). */
  async login(token) {
    const name = $("login-name").value.trim() || localStorage.getItem("pepper-grasp.name") || "operator";
    await api.post("/api/robots/{robot}/login", { token, name }, { params: { robot: this.remote } });
    toast(`Logged in to ${this.remote}`, "success");
  },
};
