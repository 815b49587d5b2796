package debris.edge;

/**
 * Where the edge listens and how often the controller talks to it.
 * <p>
 * A site sets these as process data on the smartPAD, so a new address needs no
 * new deployment; a project without the process data runs on the defaults. A
 * plain value class with no Sunrise types, so its checks run without a
 * controller.
 */
final class EdgeLink {

    /** Process data ids, as the Sunrise project declares them (README). */
    static final String IP_ID = "edgeIp";
    static final String PORT_ID = "edgePort";
    static final String SEND_PERIOD_ID = "friSendPeriodMs";

    /** The edge computer's address on the KONI network. */
    static final String DEFAULT_IP = "172.31.1.148";

    /** The UDP port the edge binds: its {@code --fri-port}, default 30200. */
    static final int DEFAULT_PORT = 30200;

    /**
     * 2 ms, as fri.send_period_ms in config/edge-iiwa.toml: the usual torque-mode
     * period, at which a session stays GOOD on an edge computer whose timing
     * would not hold at 1 ms. 1 ms only together with the file, once `edge
     * doctor` passes at 1 ms. The edge steps on the controller's timestamps and
     * reads the period from every message. Torque mode wants a command at least
     * every 5 ms; with a receive multiplier of 1 both qualify.
     */
    static final int DEFAULT_SEND_PERIOD_MS = 2;

    final String ip;
    final int port;
    final int sendPeriodMs;

    EdgeLink(String ip, int port, int sendPeriodMs) {
        if (ip == null || ip.trim().isEmpty()) {
            throw new IllegalArgumentException(IP_ID + " is empty");
        }
        if (port < 1 || port > 65535) {
            throw new IllegalArgumentException(PORT_ID + " " + port + " is not a UDP port");
        }
        if (sendPeriodMs != 1 && sendPeriodMs != 2) {
            throw new IllegalArgumentException(SEND_PERIOD_ID + " must be 1 or 2 ms, not " + sendPeriodMs);
        }
        this.ip = ip.trim();
        this.port = port;
        this.sendPeriodMs = sendPeriodMs;
    }

    /** From process data values, each {@code null} when undefined and then its default. */
    static EdgeLink of(Object ip, Object port, Object sendPeriodMs) {
        return new EdgeLink(
                ip == null ? DEFAULT_IP : ip.toString(),
                port == null ? DEFAULT_PORT : whole(PORT_ID, port),
                sendPeriodMs == null ? DEFAULT_SEND_PERIOD_MS : whole(SEND_PERIOD_ID, sendPeriodMs));
    }

    /** Process data may be typed as a number or entered as text. */
    private static int whole(String id, Object value) {
        if (value instanceof Number) {
            return ((Number) value).intValue();
        }
        try {
            return Integer.parseInt(value.toString().trim());
        } catch (NumberFormatException e) {
            throw new IllegalArgumentException(id + " is not a whole number: " + value, e);
        }
    }

    @Override
    public String toString() {
        return ip + ":" + port + ", send period " + sendPeriodMs + " ms, receive multiplier 1";
    }
}
