"""The topics table: one entry per name, every QoS a named profile with its reason."""
from capsubot_common import names, topics


def test_every_topic_is_listed_once_with_a_message_type_and_both_ends():
    listed = [topic.name for topic in topics.TOPICS]
    assert len(listed) == len(set(listed))
    for topic in topics.TOPICS:
        package, kind, name = topic.type.split('/')
        assert package and kind == 'msg' and name[0].isupper(), topic.name
        assert topic.publishers and topic.subscribers and topic.description, topic.name
        assert topic.qos in topics.PROFILES and topic.subscription_qos in topics.PROFILES


def test_the_names_are_the_suites_relative_ones_and_rosS_global_ones():
    for topic in topics.TOPICS:
        assert topic.name.startswith('/') == (topic.name in names.GLOBAL_TOPICS), topic.name
    assert topics.topic(names.PWM) is topics.PWM
    assert topics.PWM.qualified('/rail1') == '/rail1/capsubot/pwm'
    assert topics.CLOCK_TOPIC.qualified('/rail1') == '/clock'


def test_every_profile_has_a_reason_and_subscribers_can_match_their_publishers():
    assert len({profile.name for profile in topics.PROFILES}) == len(topics.PROFILES)
    for profile in topics.PROFILES:
        assert profile.reason and profile.depth >= 1, profile.name
    for topic in topics.TOPICS:
        offered, asked = topic.qos, topic.subscription_qos
        # A reliable reader does not match a best-effort writer, a transient-local reader
        # not a volatile writer.
        assert not (asked.reliability == 'reliable' and offered.reliability == 'best_effort')
        assert not (asked.durability == 'transient_local' and offered.durability == 'volatile')


def test_markdown_lists_every_topic_and_profile():
    text = topics.markdown()
    for topic in topics.TOPICS:
        assert f'| `{topic.name}` | `{topic.type}` | {topic.qos.name} |' in text
    for profile in topics.PROFILES:
        assert f'| {profile.name} | keep_last | {profile.depth} |' in text
