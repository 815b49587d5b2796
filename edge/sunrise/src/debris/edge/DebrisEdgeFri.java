package debris.edge;

import static com.kuka.roboticsAPI.motionModel.BasicMotions.positionHold;

import java.util.concurrent.TimeUnit;
import java.util.concurrent.TimeoutException;

import javax.inject.Inject;

import com.kuka.fri.FRIChannelInformation;
import com.kuka.fri.FRIConfiguration;
import com.kuka.fri.FRIJointOverlay;
import com.kuka.fri.FRISession;
import com.kuka.fri.IFRISessionListener;
import com.kuka.fri.common.ClientCommandMode;
import com.kuka.io.IIoDefinitionProvider;
import com.kuka.roboticsAPI.applicationModel.RoboticsAPIApplication;
import com.kuka.roboticsAPI.geometricModel.Tool;
import com.kuka.roboticsAPI.motionModel.IMotionContainer;
import com.kuka.roboticsAPI.motionModel.controlModeModel.PositionControlMode;
import com.kuka.roboticsAPI.uiModel.ApplicationDialogType;
import com.kuka.sensitivity.LBR;
import com.kuka.sensitivity.controlmode.JointImpedanceControlMode;

/**
 * Lends the arm to the debris edge.
 * <p>
 * Opens an FRI session to the edge computer and, once its quality is GOOD or
 * better, runs a position hold with zero joint stiffness and damping under a
 * TORQUE overlay: the controller compensates the gravity of the arm and of the
 * SoftHand (its load data), the edge's Cartesian impedance controller supplies
 * every other torque. When the quality drops or the overlay ends, the session
 * closes and the arm holds in position control until the operator chooses on
 * the smartPAD to reconnect or to end.
 */
public class DebrisEdgeFri extends RoboticsAPIApplication {

    /**
     * The SoftHand's IO group and signals: the closure command 0 (open) .. 1
     * (closed) the edge writes, and the measured closure it reads. FRI names a
     * registered signal by group and name, "SoftHand.SoftHandClose": the
     * names the edge uses, fri.hand in config/edge-iiwa.toml. Which terminal
     * channel carries each is the IO configuration's business (WorkVisual),
     * not this application's.
     */
    static final String HAND_IO_GROUP = "SoftHand";
    static final String HAND_COMMAND_IO = "SoftHandClose";
    static final String HAND_STATE_IO = "SoftHandClosure";

    /**
     * Tool template with the hand's load data: 0.50 kg, centre of mass
     * (0, 0, 60 mm) from the flange, as the edge's robot description has it
     * (config/robot/iiwa14-softhand.toml). A load the controller does not know
     * about the edge reads as a held object, so a wrong template stops here.
     */
    static final String HAND_TEMPLATE = "SoftHand";
    static final double HAND_MASS_KG = 0.50;
    static final double HAND_MASS_TOLERANCE_KG = 0.01;

    /** Long enough to start the edge after this application. */
    static final long CONNECT_TIMEOUT_S = 60;

    /**
     * How often the quality is looked at while the edge commands. The controller
     * itself leaves command mode below GOOD within its cycle; this is the
     * application's reaction on top: close, hold, ask.
     */
    static final long WATCH_PERIOD_MS = 10;

    /** Index of the Reconnect button in the dialog after a session. */
    private static final int RECONNECT = 0;

    @Inject
    private LBR robot;

    @Inject
    private IIoDefinitionProvider ioDefinitions;

    private EdgeLink link;

    /** The open session, for {@link #dispose()} when the application is stopped mid-run. */
    private volatile FRISession session;

    @Override
    public void initialize() {
        link = EdgeLink.of(
                processData(EdgeLink.IP_ID),
                processData(EdgeLink.PORT_ID),
                processData(EdgeLink.SEND_PERIOD_ID));
        getLogger().info("Edge at " + link);

        Tool hand = getApplicationData().createFromTemplate(HAND_TEMPLATE);
        double mass = hand.getLoadData().getMass();
        if (Math.abs(mass - HAND_MASS_KG) > HAND_MASS_TOLERANCE_KG) {
            throw new IllegalStateException("Tool template " + HAND_TEMPLATE + " weighs " + mass
                    + " kg; the edge expects " + HAND_MASS_KG + " kg at (0, 0, 60 mm) from the flange."
                    + " Correct the template's load data.");
        }
        hand.attachTo(robot.getFlange());
    }

    @Override
    public void run() {
        String ended;
        do {
            ended = serveEdge();
        } while (!Thread.currentThread().isInterrupted() && holdAndAsk(ended));
    }

    @Override
    public void dispose() {
        closeSession();
        super.dispose();
    }

    /** One FRI session: connect, let the edge command while the quality allows, close. Says why it ended. */
    private String serveEdge() {
        session = new FRISession(configuration());
        session.addFRISessionListener(new SessionLog());
        try {
            awaitCommandable();
            return overlay();
        } catch (EdgeUnavailable e) {
            return e.getMessage();
        } catch (RuntimeException e) {
            return "FRI failed: " + e.getMessage();
        } finally {
            closeSession();
        }
    }

    private FRIConfiguration configuration() {
        FRIConfiguration config = FRIConfiguration.createRemoteConfiguration(robot, link.ip);
        config.setPortOnRemote(link.port);
        config.setSendPeriodMilliSec(link.sendPeriodMs);
        // The edge steps its controller on every monitoring message and answers each.
        config.setReceiveMultiplier(1);
        // Exposes the two signals to the FRI client: the edge writes the output and
        // reads the input in every message. Both must be ANALOG signals in the IO
        // configuration; the edge sends and reads analog values.
        config.registerIO(ioDefinitions.getIoDefinition(HAND_IO_GROUP, HAND_COMMAND_IO));
        config.registerIO(ioDefinitions.getIoDefinition(HAND_IO_GROUP, HAND_STATE_IO));
        return config;
    }

    /** Returns once the session is ready and its quality GOOD or better. */
    private void awaitCommandable() throws EdgeUnavailable {
        getLogger().info("Waiting up to " + CONNECT_TIMEOUT_S + " s for the edge at " + link.ip + ":" + link.port);
        long deadline = System.nanoTime() + TimeUnit.SECONDS.toNanos(CONNECT_TIMEOUT_S);
        try {
            session.await(CONNECT_TIMEOUT_S, TimeUnit.SECONDS);
            // A ready session may still be FAIR; commanding needs GOOD.
            while (!commandable(session.getFRIChannelInformation())) {
                if (System.nanoTime() > deadline) {
                    throw new TimeoutException();
                }
                pause();
            }
        } catch (TimeoutException e) {
            FRIChannelInformation info = session.getFRIChannelInformation();
            throw new EdgeUnavailable("No FRI connection of GOOD quality with the edge at " + link.ip + ":"
                    + link.port + " within " + CONNECT_TIMEOUT_S + " s (session " + info.getFRISessionState()
                    + ", quality " + info.getQuality() + "). Is the edge running on the edge computer?"
                    + " Check the KONI cable and the process data " + EdgeLink.IP_ID + " and "
                    + EdgeLink.PORT_ID + ".");
        }
        FRIChannelInformation info = session.getFRIChannelInformation();
        getLogger().info("FRI quality " + info.getQuality() + ", jitter " + info.getJitter() + ", latency "
                + info.getLatency() + ": handing the arm to the edge");
    }

    /**
     * The torque overlay, until the quality drops below GOOD or the motion ends.
     * moveAsync, not move: this thread watches the quality while the overlay runs.
     */
    private String overlay() {
        // Zero stiffness and damping: the controller adds only gravity compensation
        // to the edge's torque, which carries all the damping itself.
        JointImpedanceControlMode free = new JointImpedanceControlMode(0, 0, 0, 0, 0, 0, 0);
        free.setDampingForAllJoints(0);
        FRIJointOverlay torque = new FRIJointOverlay(session, ClientCommandMode.TORQUE);
        IMotionContainer motion = robot.moveAsync(
                positionHold(free, -1, TimeUnit.SECONDS).addMotionOverlay(torque));
        while (!motion.isFinished()) {
            FRIChannelInformation info = session.getFRIChannelInformation();
            if (!commandable(info)) {
                motion.cancel();
                return "The FRI quality dropped to " + info.getQuality() + " (jitter " + info.getJitter()
                        + ", latency " + info.getLatency() + ").";
            }
            pause();
        }
        return motion.hasError()
                ? "The torque overlay ended with an error: " + motion.getErrorMessage()
                : "The torque overlay ended.";
    }

    /**
     * Holds the arm in position control while the operator decides. The hand
     * output keeps its last value: opening it here would drop a held stick.
     */
    private boolean holdAndAsk(String why) {
        getLogger().warn(why);
        IMotionContainer hold = robot.moveAsync(positionHold(new PositionControlMode(), -1, TimeUnit.SECONDS));
        try {
            int choice = getApplicationUI().displayModalDialog(ApplicationDialogType.WARNING,
                    why + "\n\nThe arm holds its position. Reconnect once the edge runs.",
                    "Reconnect", "End");
            return choice == RECONNECT;
        } finally {
            hold.cancel();
        }
    }

    /**
     * GOOD or EXCELLENT, the qualities the controller commands at. By name: the
     * quality enum sits in different packages across Sunrise.FRI releases.
     */
    private static boolean commandable(FRIChannelInformation info) {
        String quality = info.getQuality().name();
        return "GOOD".equals(quality) || "EXCELLENT".equals(quality);
    }

    private static void pause() {
        try {
            Thread.sleep(WATCH_PERIOD_MS);
        } catch (InterruptedException e) {
            // The application is being stopped: keep the flag for run() and dispose().
            Thread.currentThread().interrupt();
            throw new IllegalStateException("stopped while waiting on FRI", e);
        }
    }

    private void closeSession() {
        FRISession open = session;
        session = null;
        if (open != null) {
            open.close();
        }
    }

    /** A process data value, or null when the project declares none with this id. */
    private Object processData(String id) {
        try {
            return getApplicationData().getProcessData(id).getValue();
        } catch (RuntimeException undeclared) {
            getLogger().info("No process data " + id + ": using the default");
            return null;
        }
    }

    /** Every session change with its jitter and latency: what to read when a session drops. */
    private final class SessionLog implements IFRISessionListener {
        @Override
        public void onFRIConnectionQualityChanged(FRIChannelInformation info) {
            getLogger().info("FRI quality " + info.getQuality() + ", jitter " + info.getJitter() + ", latency "
                    + info.getLatency());
        }

        @Override
        public void onFRISessionStateChanged(FRIChannelInformation info) {
            getLogger().info("FRI session " + info.getFRISessionState());
        }
    }

    /** No commandable session within the timeout; the message says what to check. */
    private static final class EdgeUnavailable extends Exception {
        private static final long serialVersionUID = 1L;

        EdgeUnavailable(String message) {
            super(message);
        }
    }
}
