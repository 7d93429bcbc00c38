/* Webhook signing and delivery policy (server/whsign.h, server/webhook.h):
 * HMAC-SHA256 against RFC 4231's vectors, base64 against RFC 4648's, the
 * signature against the Standard Webhooks libraries' published example,
 * a fresh secret's form; the address policy for every refused kind of
 * address (IPv4, IPv6, v4-mapped), loopback released by its flag, the
 * --webhook-allow networks and their parse errors; URL checks (malformed
 * vs refused; IP literals only, so no name is ever looked up); the retry
 * schedule's doubling, cap and jitter bounds. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <stdio.h>
#include <string.h>

#include "sha256.h"
#include "webhook.h"
#include "whsign.h"

static void hex_of(const uint8_t *b, size_t n, char *out)
{
    srv_hex(b, n, out);
}

static void test_hmac_rfc4231(void **state)
{
    (void)state;
    uint8_t mac[32], key[20];
    char hex[65];
    memset(key, 0x0b, sizeof key);
    srv_hmac_sha256(key, sizeof key, "Hi There", 8, mac);
    hex_of(mac, 32, hex);
    assert_string_equal(
        hex, "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7");
    srv_hmac_sha256("Jefe", 4, "what do ya want for nothing?", 28, mac);
    hex_of(mac, 32, hex);
    assert_string_equal(
        hex, "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843");
    /* test case 6: a key longer than the block is hashed first */
    uint8_t big[131];
    memset(big, 0xaa, sizeof big);
    const char *msg = "Test Using Larger Than Block-Size Key - Hash Key First";
    srv_hmac_sha256(big, sizeof big, msg, strlen(msg), mac);
    hex_of(mac, 32, hex);
    assert_string_equal(
        hex, "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54");
}

static void test_base64(void **state)
{
    (void)state;
    static const char *const plain[] = {"", "f", "fo", "foo", "foob", "fooba", "foobar"};
    static const char *const enc[] = {"",         "Zg==",     "Zm8=",    "Zm9v",
                                      "Zm9vYg==", "Zm9vYmE=", "Zm9vYmFy"};
    char out[16];
    uint8_t back[16];
    for (int i = 0; i < 7; i++) {
        size_t n = srv_base64_encode((const uint8_t *)plain[i], strlen(plain[i]), out);
        assert_string_equal(out, enc[i]);
        assert_int_equal(n, strlen(enc[i]));
        long m = srv_base64_decode(enc[i], back, sizeof back);
        assert_int_equal(m, (long)strlen(plain[i]));
        assert_memory_equal(back, plain[i], (size_t)m);
    }
    assert_int_equal(srv_base64_decode("Zm9", back, sizeof back), -1);  /* length */
    assert_int_equal(srv_base64_decode("Zm=v", back, sizeof back), -1); /* '=' inside */
    assert_int_equal(srv_base64_decode("Z===", back, sizeof back), -1);
    assert_int_equal(srv_base64_decode("Zm9v!A==", back, sizeof back), -1); /* alphabet */
    assert_int_equal(srv_base64_decode("Zm9vYmFy", back, 5), -1);           /* room */
}

static void test_standard_webhooks_signature(void **state)
{
    (void)state;
    char sig[SRV_WHSIG_LEN + 1];
    const char *body = "{\"test\": 2432232314}";
    /* The example of the Standard Webhooks reference libraries' tests. */
    assert_int_equal(srv_whsign("whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw",
                                "msg_p5jXN8AQM9LWM0D4loKWxJek", 1614265330, body,
                                strlen(body), sig),
                     SRV_OK);
    assert_string_equal(sig, "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE=");
    assert_int_equal(srv_whsign("MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw", "m", 1, "", 0, sig),
                     SRV_EINVAL); /* no prefix */
    assert_int_equal(srv_whsign("whsec_Zm9vYmFy", "m", 1, "", 0, sig),
                     SRV_EINVAL); /* 6 bytes: under the 24 the specification asks */
    char a[SRV_WHSEC_LEN + 1], b[SRV_WHSEC_LEN + 1];
    assert_int_equal(srv_whsec_generate(a, NULL), SRV_OK);
    assert_int_equal(srv_whsec_generate(b, NULL), SRV_OK);
    assert_int_equal(strlen(a), SRV_WHSEC_LEN);
    assert_memory_equal(a, "whsec_", 6);
    assert_string_not_equal(a, b);
    uint8_t key[64];
    assert_int_equal(srv_base64_decode(a + 6, key, sizeof key), 32);
    assert_int_equal(srv_whsign(a, "msg_x", 1, "{}", 2, sig), SRV_OK);
}

static struct srv_webhooks *policy(bool loopback, const char *allow)
{
    struct srv_config c;
    srv_config_default(&c);
    c.webhook_allow_loopback = loopback;
    snprintf(c.webhook_allow, sizeof c.webhook_allow, "%s", allow);
    struct srv_webhooks *w = NULL;
    assert_int_equal(srv_webhooks_create(&w, &c, NULL), SRV_OK);
    return w;
}

static bool allowed(struct srv_webhooks *w, const char *addr, char *why, size_t cap)
{
    struct sockaddr_storage ss;
    memset(&ss, 0, sizeof ss);
    if (strchr(addr, ':')) {
        struct sockaddr_in6 *s6 = (struct sockaddr_in6 *)&ss;
        s6->sin6_family = AF_INET6;
        assert_int_equal(inet_pton(AF_INET6, addr, &s6->sin6_addr), 1);
    } else {
        struct sockaddr_in *s4 = (struct sockaddr_in *)&ss;
        s4->sin_family = AF_INET;
        assert_int_equal(inet_pton(AF_INET, addr, &s4->sin_addr), 1);
    }
    why[0] = '\0';
    return srv_webhooks_addr_allowed(w, (struct sockaddr *)&ss, why, cap);
}

static void test_address_policy(void **state)
{
    (void)state;
    char why[200];
    struct srv_webhooks *w = policy(false, "");
    static const char *const refused[][2] = {
        {"127.0.0.1", "loopback"},
        {"127.255.0.9", "loopback"},
        {"::1", "loopback"},
        {"::ffff:127.0.0.1", "loopback"},
        {"169.254.169.254", "link-local"},
        {"fe80::1", "link-local"},
        {"::ffff:169.254.0.1", "link-local"},
        {"0.0.0.0", "unspecified"},
        {"0.1.2.3", "unspecified"},
        {"::", "unspecified"},
        {"224.0.0.1", "multicast"},
        {"255.255.255.255", "multicast"},
        {"240.0.0.1", "multicast"},
        {"ff02::1", "multicast"},
    };
    for (size_t i = 0; i < sizeof refused / sizeof refused[0]; i++) {
        assert_false(allowed(w, refused[i][0], why, sizeof why));
        assert_non_null(strstr(why, refused[i][1]));
    }
    assert_true(allowed(w, "192.0.2.10", why, sizeof why));
    assert_true(allowed(w, "10.1.2.3", why, sizeof why));
    assert_true(allowed(w, "2001:db8::1", why, sizeof why));
    srv_webhooks_destroy(w);
    /* Loopback by its flag only; the allow-list narrows everything else. */
    w = policy(true, "10.0.0.0/8, 192.168.4.0/23,2001:db8:1::/48");
    assert_true(allowed(w, "127.0.0.1", why, sizeof why));
    assert_true(allowed(w, "::1", why, sizeof why));
    assert_false(allowed(w, "169.254.1.1", why, sizeof why)); /* never */
    assert_true(allowed(w, "10.200.0.1", why, sizeof why));
    assert_true(allowed(w, "192.168.5.255", why, sizeof why));
    assert_false(allowed(w, "192.168.6.0", why, sizeof why));
    assert_non_null(strstr(why, "--webhook-allow"));
    assert_false(allowed(w, "11.0.0.1", why, sizeof why));
    assert_true(allowed(w, "2001:db8:1:ffff::1", why, sizeof why));
    assert_false(allowed(w, "2001:db8:2::1", why, sizeof why));
    assert_true(allowed(w, "::ffff:10.0.0.1", why, sizeof why)); /* judged as IPv4 */
    srv_webhooks_destroy(w);
    struct srv_config c;
    srv_config_default(&c);
    struct srv_error err;
    static const char *const bad[] = {"10.0.0.0/33", "example.org", "10.0.0.0/", "::/129",
                                      "10.0.0.0/8x"};
    for (size_t i = 0; i < 5; i++) {
        snprintf(c.webhook_allow, sizeof c.webhook_allow, "%s", bad[i]);
        w = NULL;
        assert_int_equal(srv_webhooks_create(&w, &c, &err), SRV_EUSAGE);
        assert_null(w);
        assert_non_null(strstr(err.msg, "--webhook-allow"));
    }
}

static void test_check_url(void **state)
{
    (void)state;
    char why[300];
    struct srv_webhooks *w = policy(false, "");
    static const char *const malformed[] = {"",
                                            "not a url",
                                            "/relative/path",
                                            "ftp://192.0.2.1/x",
                                            "https://user:pw@192.0.2.1/x",
                                            "https://192.0.2.1/\x01",
                                            "https://192.0.2.1/caf\xc3\xa9"};
    for (size_t i = 0; i < sizeof malformed / sizeof malformed[0]; i++)
        assert_int_equal(srv_webhooks_check_url(w, malformed[i], why, sizeof why),
                         SRV_WH_URL_MALFORMED);
    char longer[2100] = "https://192.0.2.1/";
    memset(longer + strlen(longer), 'a', 1990);
    assert_int_equal(srv_webhooks_check_url(w, longer, why, sizeof why),
                     SRV_WH_URL_MALFORMED);
    assert_int_equal(
        srv_webhooks_check_url(w, "https://192.0.2.1:8443/hook?k=v", why, sizeof why),
        SRV_WH_URL_OK);
    assert_int_equal(
        srv_webhooks_check_url(w, "https://[2001:db8::5]/hook", why, sizeof why),
        SRV_WH_URL_OK);
    assert_int_equal(srv_webhooks_check_url(w, "https://127.0.0.1/x", why, sizeof why),
                     SRV_WH_URL_REFUSED);
    assert_non_null(strstr(why, "loopback"));
    assert_int_equal(
        srv_webhooks_check_url(w, "https://[::ffff:169.254.169.254]/", why, sizeof why),
        SRV_WH_URL_REFUSED);
    /* http:// only to loopback, even where the address is allowed */
    assert_int_equal(srv_webhooks_check_url(w, "http://192.0.2.1/x", why, sizeof why),
                     SRV_WH_URL_REFUSED);
    assert_non_null(strstr(why, "https"));
    srv_webhooks_destroy(w);
    w = policy(true, "");
    assert_int_equal(srv_webhooks_check_url(w, "http://127.0.0.1:9/x", why, sizeof why),
                     SRV_WH_URL_OK);
    assert_int_equal(srv_webhooks_check_url(w, "http://[::1]:9/x", why, sizeof why),
                     SRV_WH_URL_OK);
    srv_webhooks_destroy(w);
}

static void test_backoff(void **state)
{
    (void)state;
    /* base * 2^(attempt-1), times 0.75 .. 1 */
    assert_int_equal(srv_webhook_backoff_ms(1000, 1, 0), 750);
    assert_int_equal(srv_webhook_backoff_ms(1000, 1, 0.999999), 999);
    assert_int_equal(srv_webhook_backoff_ms(1000, 2, 0), 1500);
    assert_int_equal(srv_webhook_backoff_ms(1000, 4, 0.5), 7000);
    /* capped at an hour, however many attempts */
    assert_int_equal(srv_webhook_backoff_ms(5000, 40, 0), 2700000);
    assert_int_equal(srv_webhook_backoff_ms(5000, 1000000, 0.999999), 3599999);
    for (int a = 1; a < 30; a++)
        assert_true(srv_webhook_backoff_ms(5000, a + 1, 0) >=
                        srv_webhook_backoff_ms(5000, a, 0.999999) ||
                    srv_webhook_backoff_ms(5000, a + 1, 0) == 2700000);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_hmac_rfc4231),
        cmocka_unit_test(test_base64),
        cmocka_unit_test(test_standard_webhooks_signature),
        cmocka_unit_test(test_address_policy),
        cmocka_unit_test(test_check_url),
        cmocka_unit_test(test_backoff),
    };
    return cmocka_run_group_tests_name("webhook", tests, NULL, NULL);
}
