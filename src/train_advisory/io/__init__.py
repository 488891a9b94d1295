"""Input and output at the edges: the one input checker, file formats, TTOBench, bags, the topic
contract, bundled data."""
